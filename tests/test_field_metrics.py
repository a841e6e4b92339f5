"""The segmentation field's metrics (boundary F1 at 0/1/2 steps, edit score, F1 at segment IoU), each checked against a
hand-worked case or a brute-force count."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from trainers.core import metrics
from trainers.core.evaluation import mapped_labels


def _lev_brute(a, b) -> int:
    """Edit distance by its recursive definition (exponential; tiny inputs only)."""
    if not a:
        return len(b)
    if not b:
        return len(a)
    return min(_lev_brute(a[1:], b) + 1, _lev_brute(a, b[1:]) + 1, _lev_brute(a[1:], b[1:]) + (a[0] != b[0]))


def test_levenshtein_matches_its_definition():
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = list(rng.integers(0, 3, rng.integers(0, 6)))
        b = list(rng.integers(0, 3, rng.integers(0, 6)))
        assert metrics.levenshtein(a, b) == _lev_brute(a, b), (a, b)
    assert metrics.levenshtein("kitten", "sitting") == 3


def test_segment_runs():
    assert metrics.segment_runs(np.array([2, 2, 0, 0, 0, 2])) == [(2, 0, 2), (0, 2, 5), (2, 5, 6)]
    assert metrics.segment_runs(np.array([], dtype=int)) == []


def test_edit_score_hand_worked():
    t = np.array([0, 0, 0, 1, 1, 1, 2, 2])
    assert metrics.edit_score([np.array([0, 0, 1, 1, 1, 1, 2, 2])], [t]) == 1.0  # boundaries off, order right
    # over-segmented: 0 3 0 1 2 against 0 1 2 is two edits of five segments
    assert metrics.edit_score([np.array([0, 0, 3, 0, 1, 1, 2, 2])], [t]) == pytest.approx(1 - 2 / 5)
    # the mean over demos, not over segments
    assert metrics.edit_score([t, np.array([0, 0, 3, 0, 1, 1, 2, 2])], [t, t]) == pytest.approx((1 + 0.6) / 2)


def test_segmental_f1_hand_worked():
    t = np.array([0] * 10 + [1] * 10)
    p = np.array([0] * 4 + [1] * 16)  # IoU 4/10 with the first true segment, 10/16 with the second
    assert metrics.segmental_f1([p], [t], 0.10)["f1"] == 1.0
    assert metrics.segmental_f1([p], [t], 0.25)["f1"] == 1.0
    r = metrics.segmental_f1([p], [t], 0.50)  # one hit, one false positive, one miss
    assert (r["precision"], r["recall"], r["f1"]) == (0.5, 0.5, 0.5)


def test_segmental_f1_counts_a_second_hit_on_one_true_segment_as_a_false_positive():
    t = np.array([0] * 10)
    p = np.array([0] * 3 + [1] * 2 + [0] * 5)  # IoU 0.3 and 0.5 with the one true segment; label 1 matches nothing
    r = metrics.segmental_f1([p], [t], 0.25)
    assert r["precision"] == pytest.approx(1 / 3) and r["recall"] == 1.0 and r["f1"] == pytest.approx(0.5)


def _segmental_f1_brute(p, t, iou):
    """The same rule, written as loops over every step pair (the IoU from step sets)."""
    tp = fp = 0
    truth = metrics.segment_runs(t)
    used = set()
    for label, a, b in metrics.segment_runs(p):
        mine = set(range(a, b))
        ious = [
            (len(mine & set(range(ta, tb))) / len(mine | set(range(ta, tb))), j)
            for j, (tl, ta, tb) in enumerate(truth)
            if tl == label
        ]
        best, j = max(ious, default=(0.0, -1), key=lambda x: (x[0], -x[1]))
        if j >= 0 and best >= iou and j not in used:
            tp += 1
            used.add(j)
        else:
            fp += 1
    fn = len(truth) - len(used)
    prec, rec = (tp / (tp + fp) if tp + fp else 0.0), (tp / (tp + fn) if tp + fn else 0.0)
    return 2 * prec * rec / (prec + rec) if prec + rec else 0.0


def test_segmental_f1_matches_a_brute_force_count():
    rng = np.random.default_rng(1)
    for _ in range(100):
        t = np.repeat(rng.integers(0, 3, 4), rng.integers(1, 6, 4))
        p = np.repeat(rng.integers(0, 3, 5), rng.integers(1, 5, 5))[: len(t)]
        p = np.pad(p, (0, len(t) - len(p)), mode="edge")
        for iou in metrics.IOU_THRESHOLDS:
            assert metrics.segmental_f1([p], [t], iou)["f1"] == pytest.approx(_segmental_f1_brute(p, t, iou))


def test_boundary_f1_at_the_field_tolerances():
    t = np.array([0] * 10 + [1] * 10)
    p = np.array([0] * 11 + [1] * 9)  # one step late
    scores = metrics.field_scores([p], [t])["boundary_f1_at"]
    assert scores == {"0": 0.0, "1": 1.0, "2": 1.0}


def test_field_scores_of_relabelled_predictions_after_the_mapping():
    t = [np.array([0] * 5 + [1] * 5 + [2] * 5)]
    p = [np.array([2] * 5 + [0] * 5 + [1] * 5)]  # the model's own names for the true segments
    matched = mapped_labels(p, {2: 0, 0: 1, 1: 2})
    f = metrics.field_scores(matched, t)
    assert f["edit"] == 1.0 and set(f["f1_at_iou"].values()) == {1.0} and set(f["boundary_f1_at"].values()) == {1.0}
    unmatched = mapped_labels(p, {2: 0, 0: 1})  # primitive 1 matched to nothing: a label no true step has
    assert int(unmatched[0][-1]) < 0 and metrics.field_scores(unmatched, t)["f1_at_iou"]["0.50"] == pytest.approx(
        2 * (2 / 3) * (2 / 3) / (4 / 3)
    )


@pytest.mark.parametrize("n", range(1, 5))
def test_a_perfect_segmentation_scores_one_everywhere(n):
    for labels in itertools.product(range(2), repeat=n):
        t = np.repeat(np.array(labels), 3)
        f = metrics.field_scores([t], [t])
        assert f["edit"] == 1.0 and set(f["f1_at_iou"].values()) == {1.0} and set(f["boundary_f1_at"].values()) == {1.0}


# ---------------------------------------------------------------- the K-given protocol


def _k_segments_brute(logp, k):
    t_len, m = logp.shape
    best = None
    for z in itertools.product(range(m), repeat=t_len):
        z = np.array(z)
        if 1 + np.sum(z[1:] != z[:-1]) == k:
            v = logp[np.arange(t_len), z].sum()
            if best is None or v > best + 1e-12:
                best = v
    return best


def test_k_segments_is_the_best_labelling_with_exactly_k_runs():
    rng = np.random.default_rng(2)
    for _ in range(150):
        t_len, m = int(rng.integers(1, 7)), int(rng.integers(2, 4))
        k = int(rng.integers(1, t_len + 1))
        logp = np.log(rng.dirichlet(np.ones(m), size=t_len))
        z = metrics.k_segments(logp, k)
        assert 1 + np.sum(z[1:] != z[:-1]) == k
        assert logp[np.arange(t_len), z].sum() == pytest.approx(_k_segments_brute(logp, k))


def test_k_given_labels_fill_the_segments_in_the_given_order():
    lam = np.array([[0.9, 0.1], [0.8, 0.2], [0.3, 0.7], [0.2, 0.8], [0.6, 0.4]])
    assert metrics.k_given_labels(np.log(lam), [5, 7, 9]).tolist() == [5, 5, 7, 7, 9]
    # a model that cannot tell the segments apart still gets K segments; their labels come from the order alone
    flat = np.log(np.full((6, 3), 1 / 3))
    z = metrics.k_given_labels(flat, [2, 0])
    assert z[0] == 2 and z[-1] == 0 and 1 + np.sum(z[1:] != z[:-1]) == 2


def test_k_given_labels_of_a_one_primitive_model_are_equal_segments():
    z = metrics.k_given_labels(np.zeros((9, 1)), [4, 5, 6])
    assert z.tolist() == [4, 4, 4, 5, 5, 5, 6, 6, 6]
    assert metrics.k_given_labels(np.zeros((2, 1)), [4, 5, 6]).tolist() == [4, 5]  # no more segments than steps


def test_many_demos_at_once_give_each_demo_s_own_best():
    rng = np.random.default_rng(3)
    logps = [np.log(rng.dirichlet(np.ones(3), size=int(n))) for n in rng.integers(1, 9, 12)]
    ks = [int(rng.integers(1, len(lp) + 1)) for lp in logps]
    many = metrics.k_segments_many(logps, ks)
    for lp, k, z in zip(logps, ks, many):
        assert lp[np.arange(len(lp)), z].sum() == pytest.approx(_k_segments_brute(lp, k))
    orders = [list(range(10, 10 + k)) for k in ks]
    assert all(
        np.array_equal(a, metrics.k_given_labels(lp, o))
        for a, lp, o in zip(metrics.k_given_labels_many(logps, orders), logps, orders)
    )
