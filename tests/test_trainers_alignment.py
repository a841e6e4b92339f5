"""trainers.core.alignment and its TACO / CTC wrappers, checked against brute-force path enumeration."""

import itertools

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from trainers.core.alignment import monotonic_log_likelihood, monotonic_posteriors, monotonic_viterbi
from trainers.methods.ctc import ctc_log_likelihood
from trainers.methods.taco import taco_log_likelihood

# Mixed batch: full length, single path (T_b == S_b), a one-step episode, one-position sketches.
T, L = 8, 3
LENGTHS = torch.tensor([8, 6, 3, 1, 7, 5])
SKETCH = torch.tensor([3, 2, 3, 1, 1, 3])
GARBAGE = 1e4


def _padding(lengths=LENGTHS, sketch_lengths=SKETCH, T=T, L=L):
    """Bool ``(B, T, L)``: True on padded steps or positions."""
    step = torch.arange(T)[None, :, None] >= lengths[:, None, None]
    pos = torch.arange(L)[None, None, :] >= sketch_lengths[:, None, None]
    return step | pos


def _scores(seed, n, scale=2.0):
    """``n`` float64 ``(B, T, L)`` tensors of real scores with large random garbage in the padding."""
    g = torch.Generator().manual_seed(seed)
    pad = _padding()
    out = []
    for _ in range(n):
        x = scale * torch.randn(len(LENGTHS), T, L, generator=g, dtype=torch.float64)
        garbage = GARBAGE * torch.randn(x.shape, generator=g, dtype=torch.float64)
        out.append(torch.where(pad, garbage, x).requires_grad_(True))
    return out


def _paths(T_b, S_b):
    """Every monotone path of ``T_b`` steps from position 0 to ``S_b - 1``, as int64 tensors."""
    for advance_steps in itertools.combinations(range(1, T_b), S_b - 1):
        z = torch.zeros(T_b, dtype=torch.int64)
        for t in advance_steps:
            z[t:] += 1
        yield z


def _path_score(b, z, emission, stay=None, advance=None):
    """Score of path ``z`` of element ``b``; transitions into step t use step t and the previous position."""
    t = torch.arange(len(z))
    score = emission[b, t, z].sum()
    if stay is not None and len(z) > 1:
        prev, moved = z[:-1], z[1:] > z[:-1]
        score = score + torch.where(moved, advance[b, t[1:], prev], stay[b, t[1:], prev]).sum()
    return score


def _taco_path_score(b, z, action_logp, stop_logits):
    score = action_logp[b, torch.arange(len(z)), z].sum()
    for t in range(1, len(z)):
        stop = stop_logits[b, t, z[t - 1]]
        score = score + (F.logsigmoid(stop) if z[t] == z[t - 1] + 1 else F.logsigmoid(-stop))
    return score


def _brute(path_score, *inputs, lengths=LENGTHS, sketch_lengths=SKETCH):
    """Per element: list of (path, score) over all matching paths."""
    return [
        [(z, path_score(b, z, *inputs)) for z in _paths(int(T_b), int(S_b))]
        for b, (T_b, S_b) in enumerate(zip(lengths, sketch_lengths))
    ]


def _brute_log_likelihood(path_score, *inputs):
    return torch.stack(
        [torch.logsumexp(torch.stack([s for _, s in paths]), 0) for paths in _brute(path_score, *inputs)]
    )


def _assert_value_and_grads_match(ours, theirs, inputs):
    torch.testing.assert_close(ours, theirs, rtol=1e-10, atol=1e-10)
    weights = torch.linspace(0.5, 2.0, len(ours), dtype=torch.float64)  # catches mixing across elements
    g_ours = torch.autograd.grad((ours * weights).sum(), inputs)
    g_theirs = torch.autograd.grad((theirs * weights).sum(), inputs, allow_unused=True)
    for a, b in zip(g_ours, g_theirs):
        torch.testing.assert_close(a, torch.zeros_like(a) if b is None else b, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("seed", range(3))
def test_generic_matches_brute_force_value_and_gradients(seed):
    emission, stay, advance = _scores(seed, 3)
    ours = monotonic_log_likelihood(emission, stay, advance, LENGTHS, SKETCH)
    theirs = _brute_log_likelihood(_path_score, emission, stay, advance)
    _assert_value_and_grads_match(ours, theirs, (emission, stay, advance))


@pytest.mark.parametrize("seed", range(3))
def test_taco_matches_brute_force_value_and_gradients(seed):
    action_logp, stop_logits = _scores(seed, 2)
    ours = taco_log_likelihood(action_logp, stop_logits, LENGTHS, SKETCH)
    theirs = _brute_log_likelihood(_taco_path_score, action_logp, stop_logits)
    _assert_value_and_grads_match(ours, theirs, (action_logp, stop_logits))


@pytest.mark.parametrize("seed", range(3))
def test_ctc_matches_brute_force_value_and_gradients(seed):
    (label_logp,) = _scores(seed, 1)
    ours = ctc_log_likelihood(label_logp, LENGTHS, SKETCH)
    theirs = _brute_log_likelihood(_path_score, label_logp)
    _assert_value_and_grads_match(ours, theirs, (label_logp,))


def test_padding_gets_zero_gradient_and_does_not_change_results():
    action_logp, stop_logits = _scores(0, 2)
    ll = taco_log_likelihood(action_logp, stop_logits, LENGTHS, SKETCH)
    grads = torch.autograd.grad(ll.sum(), (action_logp, stop_logits))
    pad = _padding()
    for g in grads:
        assert torch.isfinite(g).all() and (g[pad] == 0).all()
        assert (g[~pad] != 0).any()

    other_logp, other_stop = _scores(1, 2)  # different garbage (and real values, restored below)
    other_logp = torch.where(pad, other_logp, action_logp).detach()
    other_stop = torch.where(pad, -other_stop, stop_logits).detach()
    assert torch.equal(taco_log_likelihood(other_logp, other_stop, LENGTHS, SKETCH), ll.detach())
    assert torch.equal(
        monotonic_posteriors(other_logp, None, None, LENGTHS, SKETCH),
        monotonic_posteriors(action_logp, None, None, LENGTHS, SKETCH),
    )
    assert [p.tolist() for p in monotonic_viterbi(other_logp, None, None, LENGTHS, SKETCH)] == [
        p.tolist() for p in monotonic_viterbi(action_logp, None, None, LENGTHS, SKETCH)
    ]


def _distinct_neighbour_sketch(g, length, n_labels):
    labels = [int(torch.randint(1, n_labels + 1, (), generator=g))]
    while len(labels) < length:
        c = int(torch.randint(1, n_labels + 1, (), generator=g))
        if c != labels[-1]:
            labels.append(c)
    return labels


def test_no_blank_ctc_agrees_with_torch_ctc_loss_when_blank_is_impossible():
    g = torch.Generator().manual_seed(0)
    n_labels, T_max, S_max = 5, 12, 4
    lengths, sketch_lengths = torch.tensor([12, 9, 4, 7]), torch.tensor([4, 3, 4, 1])
    B = len(lengths)
    logits = torch.randn(T_max, B, n_labels + 1, generator=g, dtype=torch.float64)
    logits[..., 0] = -1e4  # class 0 is the blank, here with probability ~exp(-1e4) = 0
    logits.requires_grad_(True)
    log_probs = logits.log_softmax(-1)
    sketches = torch.zeros(B, S_max, dtype=torch.int64)
    for b, S_b in enumerate(sketch_lengths.tolist()):
        sketches[b, :S_b] = torch.tensor(_distinct_neighbour_sketch(g, S_b, n_labels))

    label_logp = log_probs.permute(1, 0, 2).gather(2, sketches[:, None, :].expand(B, T_max, S_max))
    ours = ctc_log_likelihood(label_logp, lengths, sketch_lengths)
    theirs = -F.ctc_loss(log_probs, sketches, lengths, sketch_lengths, blank=0, reduction="none")
    torch.testing.assert_close(ours, theirs, rtol=1e-9, atol=1e-9)
    (g_ours,) = torch.autograd.grad(ours.sum(), logits, retain_graph=True)
    (g_theirs,) = torch.autograd.grad(theirs.sum(), logits)
    torch.testing.assert_close(g_ours, g_theirs, rtol=1e-7, atol=1e-9)


def test_long_float32_episode_has_finite_value_and_gradients():
    g = torch.Generator().manual_seed(0)
    B, T_long, L_long = 2, 400, 4
    lengths, sketch_lengths = torch.tensor([400, 250]), torch.tensor([4, 3])
    action_logp = (-50 * torch.rand(B, T_long, L_long, generator=g)).requires_grad_(True)
    stop_logits = (3 * torch.randn(B, T_long, L_long, generator=g)).requires_grad_(True)

    ll = taco_log_likelihood(action_logp, stop_logits, lengths, sketch_lengths)
    assert ll.dtype == torch.float32 and torch.isfinite(ll).all()
    for g_ in torch.autograd.grad(ll.sum(), (action_logp, stop_logits)):
        assert torch.isfinite(g_).all()
    ll64 = taco_log_likelihood(action_logp.double(), stop_logits.double(), lengths, sketch_lengths)
    torch.testing.assert_close(ll.double(), ll64, rtol=1e-5, atol=0)

    ctc = ctc_log_likelihood(action_logp, lengths, sketch_lengths)
    assert torch.isfinite(ctc).all()
    (g_ctc,) = torch.autograd.grad(ctc.sum(), action_logp)
    assert torch.isfinite(g_ctc).all()
    post = monotonic_posteriors(action_logp, None, None, lengths, sketch_lengths)
    torch.testing.assert_close(post, g_ctc)


@pytest.mark.parametrize("seed", range(3))
def test_viterbi_is_the_brute_force_argmax_path(seed):
    emission, stay, advance = _scores(seed, 3)
    paths = monotonic_viterbi(emission, stay, advance, LENGTHS, SKETCH)
    assert len(paths) == len(LENGTHS)
    for b, candidates in enumerate(_brute(_path_score, emission, stay, advance)):
        best, _ = max(candidates, key=lambda c: float(c[1].detach()))
        path = paths[b]
        assert isinstance(path, np.ndarray) and path.dtype == np.int64 and len(path) == LENGTHS[b]
        assert path[0] == 0 and path[-1] == SKETCH[b] - 1 and set(np.diff(path)) <= {0, 1}
        assert path.tolist() == best.tolist()


def test_viterbi_follows_a_clear_segmentation():
    emission = torch.full((1, 6, 3), -5.0)
    truth = [0, 0, 1, 1, 1, 2]
    emission[0, torch.arange(6), torch.tensor(truth)] = 0.0
    (path,) = monotonic_viterbi(emission, None, None, torch.tensor([6]), torch.tensor([3]))
    assert path.tolist() == truth


@pytest.mark.parametrize("seed", range(2))
def test_posteriors_are_brute_force_marginals(seed):
    emission, stay, advance = _scores(seed, 3)
    post = monotonic_posteriors(emission, stay, advance, LENGTHS, SKETCH)
    expected = torch.zeros_like(post)
    for b, candidates in enumerate(_brute(_path_score, emission, stay, advance)):
        weights = torch.softmax(torch.stack([s for _, s in candidates]).detach(), 0)
        for (z, _), w in zip(candidates, weights):
            expected[b, torch.arange(len(z)), z] += w
    torch.testing.assert_close(post, expected, rtol=1e-10, atol=1e-12)
    assert not post.requires_grad
    real_steps = torch.arange(T)[None, :] < LENGTHS[:, None]
    torch.testing.assert_close(post.sum(-1)[real_steps], torch.ones(int(real_steps.sum()), dtype=post.dtype))
    assert (post[_padding()] == 0).all()


def test_sketch_longer_than_episode_is_an_error_naming_the_element():
    emission = torch.zeros(3, 5, 4)
    with pytest.raises(ValueError, match="batch element 1"):
        ctc_log_likelihood(emission, torch.tensor([5, 2, 4]), torch.tensor([3, 3, 4]))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(stay=torch.zeros(2, 5, 3)), "stay"),
        (dict(advance=torch.zeros(2, 4, 4)), "advance"),
        (dict(lengths=torch.tensor([5, 5, 5])), "lengths"),
        (dict(sketch_lengths=torch.tensor([2.0, 1.0])), "sketch_lengths"),
        (dict(lengths=torch.tensor([6, 5])), r"lengths\[0\]"),
        (dict(sketch_lengths=torch.tensor([1, 0])), r"sketch_lengths\[1\]"),
        (dict(sketch_lengths=torch.tensor([5, 1])), r"sketch_lengths\[0\]"),
        (dict(emission=torch.zeros(2, 5)), "emission"),
    ],
)
def test_bad_inputs_raise_clear_errors(kwargs, match):
    args = dict(
        emission=torch.zeros(2, 5, 4),
        stay=None,
        advance=None,
        lengths=torch.tensor([5, 3]),
        sketch_lengths=torch.tensor([2, 1]),
    )
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        monotonic_log_likelihood(**args)


def test_taco_shape_mismatch_names_stop_logits():
    with pytest.raises(ValueError, match="stop_logits"):
        taco_log_likelihood(torch.zeros(2, 5, 3), torch.zeros(2, 5, 2), torch.tensor([5, 3]), torch.tensor([2, 1]))


def _fill_padding(x, values):
    """Copy of ``x`` (a new leaf) whose padding holds ``values`` in random places."""
    pad = _padding()
    which = torch.randint(len(values), pad.shape, generator=torch.Generator().manual_seed(len(values)))
    fill = torch.tensor(values, dtype=x.dtype)[which]
    return torch.where(pad, fill, x.detach()).requires_grad_(True)


def test_infinite_and_nan_padding_is_ignored():
    inf, nan = float("inf"), float("nan")
    pad = _padding()
    emission, stay, advance = _scores(0, 3)
    weird = [_fill_padding(x, [-inf, inf, nan]) for x in (emission, stay, advance)]
    ll = monotonic_log_likelihood(*weird, LENGTHS, SKETCH)
    assert torch.equal(ll, monotonic_log_likelihood(emission, stay, advance, LENGTHS, SKETCH))
    for g in torch.autograd.grad(ll.sum(), weird):
        assert torch.isfinite(g).all() and (g[pad] == 0).all()
    assert torch.isfinite(monotonic_posteriors(*weird, LENGTHS, SKETCH)).all()

    # TACO: NaN stop logits would give NaN gradients inside logsigmoid itself, so +-inf only.
    action_logp, stop_logits = _scores(1, 2)
    weird = [_fill_padding(action_logp, [-inf, inf, nan]), _fill_padding(stop_logits, [inf, -inf])]
    ll = taco_log_likelihood(*weird, LENGTHS, SKETCH)
    assert torch.equal(ll, taco_log_likelihood(action_logp, stop_logits, LENGTHS, SKETCH))
    for g in torch.autograd.grad(ll.sum(), weird):
        assert torch.isfinite(g).all() and (g[pad] == 0).all()


def test_forward_backward_gradients_equal_autograd_through_the_recursion():
    """The custom backward (posteriors by forward-backward, in float64) against autograd through the forward recursion on
    TACO-like scores of long episodes: in float64 the same value and gradients to 1e-9; a float32 input gets the
    float32 value of today's recursion to 1e-6 and gradients within 1e-6 of the float64 ones."""
    from trainers.core import alignment

    g = torch.Generator().manual_seed(3)
    B, T, L = 4, 300, 4
    lengths, sketch = torch.tensor([300, 211, 97, 4]), torch.tensor([4, 3, 4, 2])
    em64 = -20 * torch.rand(B, T, L, generator=g, dtype=torch.float64)
    stop64 = 3 * torch.randn(B, T, L, generator=g, dtype=torch.float64)
    weights = torch.linspace(0.5, 2.0, B, dtype=torch.float64)

    def value_and_grads(em, stop, custom: bool):
        em, stop = em.clone().requires_grad_(True), stop.clone().requires_grad_(True)
        stay, advance = torch.nn.functional.logsigmoid(-stop), torch.nn.functional.logsigmoid(stop)
        if custom:
            v = monotonic_log_likelihood(em, stay, advance, lengths, sketch)
        else:
            alpha, _ = alignment._forward(
                *alignment._masked_scores(em, stay, advance, lengths, sketch), lengths, sketch, viterbi=False
            )
            v = alpha.gather(1, (sketch - 1)[:, None]).squeeze(1)
        return v, torch.autograd.grad((v * weights.to(v.dtype)).sum(), (em, stop))

    ref_v, ref_g = value_and_grads(em64, stop64, custom=False)
    v, grads = value_and_grads(em64, stop64, custom=True)
    torch.testing.assert_close(v, ref_v, rtol=1e-12, atol=0)
    for a, b in zip(grads, ref_g):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)
    v32, grads32 = value_and_grads(em64.float(), stop64.float(), custom=True)
    old32, _ = value_and_grads(em64.float(), stop64.float(), custom=False)
    assert v32.dtype == torch.float32 and all(x.dtype == torch.float32 for x in grads32)
    torch.testing.assert_close(v32, old32, rtol=1e-6, atol=0)
    for a, b in zip(grads32, ref_g):
        torch.testing.assert_close(a.double(), b, rtol=1e-6, atol=1e-6)
