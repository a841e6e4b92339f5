"""trainers.core.metrics: accuracy, Hungarian matching on rectangular confusions, boundary F1."""

import numpy as np
import pytest

from trainers.core import metrics


def test_action_mse_means_over_steps_and_dims():
    p = [np.zeros((2, 3)), np.ones((1, 3))]
    t = [np.ones((2, 3)), np.ones((1, 3))]
    assert metrics.action_mse(p, t) == pytest.approx(6 / 9)
    with pytest.raises(ValueError):
        metrics.action_mse(np.zeros((2, 3)), np.zeros((2, 2)))


def test_label_accuracy_and_confusion():
    pred, true = np.array([0, 0, 1, 2]), np.array([0, 1, 1, 1])
    assert metrics.label_accuracy(pred, true) == 0.5
    c = metrics.confusion_matrix(pred, true, 3, 2)
    assert c.shape == (3, 2) and c.tolist() == [[1, 1], [0, 1], [0, 1]]
    with pytest.raises(ValueError):
        metrics.confusion_matrix(pred, true, 2, 2)


def test_hungarian_recovers_a_permutation():
    true = np.repeat([0, 1, 2], 10)
    pred = np.array([2, 0, 1])[true]
    acc, mapping = metrics.hungarian_accuracy(pred, true, 3, 3)
    assert acc == 1.0 and mapping == {2: 0, 0: 1, 1: 2}


def test_hungarian_extra_predicted_primitives_count_as_errors():
    true = np.array([0] * 6 + [1] * 4)
    pred = np.array([0] * 3 + [2] * 3 + [1] * 4)  # primitive 2 splits true 0: unmatched -> errors
    acc, mapping = metrics.hungarian_accuracy(pred, true, 3, 2)
    assert acc == pytest.approx(0.7) and len(mapping) == 2


def test_hungarian_fixed_pairs_are_kept():
    true = np.array([0, 0, 1, 1])
    pred = np.array([1, 1, 0, 0])
    acc_free, _ = metrics.hungarian_accuracy(pred, true, 2, 2)
    acc_fixed, mapping = metrics.hungarian_accuracy(pred, true, 2, 2, fixed={0: 0})
    assert acc_free == 1.0 and acc_fixed == 0.0 and mapping == {0: 0, 1: 1}


def test_boundary_f1_with_tolerance():
    true = [np.array([0] * 10 + [1] * 10 + [2] * 10)]
    near = [np.array([0] * 12 + [1] * 9 + [2] * 9)]
    assert metrics.boundary_f1(near, true, tolerance=2)["f1"] == 1.0
    assert metrics.boundary_f1(near, true, tolerance=1)["f1"] == pytest.approx(0.5)
    flicker = [np.array([0, 1] * 15)]
    r = metrics.boundary_f1(flicker, true, tolerance=0)
    assert r["recall"] == 1.0 and r["precision"] < 0.1


def test_switch_lags_are_signed_and_report_missed_switches():
    from trainers.core.metrics import switch_lags

    true = [np.array([0, 0, 0, 1, 1, 1, 2, 2]), np.array([0, 0, 1, 1])]
    pred = [np.array([0, 0, 0, 0, 1, 2, 2, 2]), np.array([0, 0, 0, 0])]
    lags = switch_lags(pred, true, window=3)
    assert lags == {(0, 1): [1, None], (1, 2): [-1]}
    assert switch_lags(pred, true, window=0) == {(0, 1): [None, None], (1, 2): [None]}


def test_switch_lag_summary_maps_discovered_primitives():
    from trainers.core.evaluation import _switch_lag_summary

    true = [np.array([0, 0, 1, 1, 1])]
    pred = [np.array([0, 0, 0, 2, 2])]  # model primitive 2 is the discovered one, matched to true label 1
    s = _switch_lag_summary(pred, true, {0: 0, 2: 1}, ["reach", "grasp"])
    assert s["reach->grasp"] == {"mean": 1.0, "median": 1.0, "found": 1, "missed": 0}
    assert s["all"]["found"] == 1
    assert _switch_lag_summary(pred, true, {0: 0, 1: 1}, ["reach", "grasp"])["reach->grasp"]["missed"] == 1
