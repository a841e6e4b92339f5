"""PICO model and training: shapes, masking, freezing, determinism, label recovery on synthetic data."""

import dataclasses

import numpy as np
import pytest
import torch
from synthetic import two_primitive_dataset

from trainers.core.data import Normalizer, ResolvedFeatures, SequenceData, pad_batch, sequence_data, training_batches
from trainers.core.gru import MAX_FAST_ROWS, gru, use_fast_gru
from trainers.core.loop import masked_mse
from trainers.core.nets import BidirectionalRNN, RecurrentEncoder, StackedMLP, reverse_within_lengths
from trainers.methods.bc import GRUBCModel
from trainers.methods.library import PretrainConfig, pretrain_library
from trainers.methods.pico import PicoConfig, PicoModel, blend_actions, fit_pico

torch.set_num_threads(1)


def small_model(**kw):
    """A 3-primitive PICO model on 5-D states (``slots=(2, 5)``: 3 one-feature slots after 2 shared features)."""
    torch.manual_seed(0)
    args = dict(
        state_size=5,
        action_size=3,
        library_names=["a", "b"],
        gap_names=["new_0"],
        encoder=[8],
        hidden=8,
        primitive_hidden=[16],
    )
    args.update(kw)
    return PicoModel(**args)


def test_forward_shapes_and_blend():
    m = small_model()
    x = torch.randn(4, 7, 5)
    out = m(x)
    assert out.action.shape == (4, 7, 3) and out.lam.shape == (4, 7, 3)
    assert out.h.shape == (4, 7, 8) and out.primitive_actions.shape == (4, 7, 3, 3)
    assert torch.allclose(out.lam.sum(-1), torch.ones(4, 7))
    assert torch.allclose(out.action, (out.lam[..., None] * out.primitive_actions).sum(-2), atol=1e-6)
    assert m.primitive_names == ["a", "b", "new_0"]


def test_stacked_mlp_matches_separate_networks():
    torch.manual_seed(0)
    net = StackedMLP(3, 4, [6, 5], 2)
    x = torch.randn(10, 4)
    y = net(x)
    for k in range(3):
        h = x
        for i, (W, b) in enumerate(zip(net.weights, net.biases)):
            h = h @ W[k] + b[k]
            if i < len(net.weights) - 1:
                h = torch.relu(h)
        assert torch.allclose(y[:, k], h, atol=1e-5)
    sel = net.select([2, 0])
    assert torch.allclose(sel(x), y[:, [2, 0]], atol=1e-6)


@pytest.mark.parametrize("inputs", [None, [[0, 1], [1, 2], [2, 3]]], ids=["shared input", "slot inputs"])
def test_forward_own_equals_the_gathered_full_forward_in_value_and_gradient(inputs):
    torch.manual_seed(0)
    net = StackedMLP(3, 4, [6, 5], 2, inputs=inputs)
    x, which = torch.randn(13, 4), torch.tensor([2, 0, 2, 2, 1, 0, 2, 0, 0, 2, 2, 2, 0])  # unsorted, network 1 once
    target = torch.randn(13, 2)
    grads = []
    for f in (lambda: net(x)[torch.arange(13), which], lambda: net.forward_own(x, which)):
        net.zero_grad()
        out = f()
        ((out - target) ** 2).sum().backward()
        grads.append((out.detach(), [p.grad.clone() for p in net.parameters()]))
    (full, g_full), (own, g_own) = grads
    assert torch.allclose(own, full, atol=1e-6)  # the same rows through the same weights
    assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(g_full, g_own))
    assert net.forward_own(x, torch.ones(13, dtype=torch.long)).shape == (13, 2)  # one network only
    assert net.forward_own(x[:0], which[:0]).shape == (0, 2)
    with pytest.raises(ValueError, match="one network per row"):
        net.forward_own(x, which[:5])


def test_blend_actions():
    lam = torch.tensor([[0.25, 0.75]])
    prim = torch.tensor([[[1.0, 0.0], [0.0, 2.0]]])
    assert torch.allclose(blend_actions(lam, prim), torch.tensor([[0.25, 1.5]]))


@pytest.mark.parametrize("bidirectional,slots", [(False, None), (True, None), (False, (2, 5)), (True, (2, 5))])
def test_padding_changes_neither_loss_nor_gradients(bidirectional, slots):
    m = small_model(bidirectional=bidirectional, freeze_library=False, slots=slots)
    torch.manual_seed(1)
    x, a = torch.randn(2, 6, 5), torch.randn(2, 6, 3)
    mask = torch.tensor([[1] * 6, [1] * 4 + [0] * 2], dtype=torch.bool)

    def loss_and_grads(xx, aa, mm):
        m.zero_grad()
        loss = masked_mse(m(xx, mm).action, aa, mm)
        loss.backward()
        return loss.detach(), [p.grad.clone() for p in m.parameters()]

    l1, g1 = loss_and_grads(x, a, mask)
    pad = 5  # more padding with garbage values
    xp = torch.cat([x, 100 * torch.randn(2, pad, 5)], 1)
    ap = torch.cat([a, 100 * torch.randn(2, pad, 3)], 1)
    mp = torch.cat([mask, torch.zeros(2, pad, dtype=torch.bool)], 1)
    xp[1, 4:6] = 50.0
    l2, g2 = loss_and_grads(xp, ap, mp)
    assert torch.allclose(l1, l2, atol=1e-6)
    for u, v in zip(g1, g2):
        assert torch.allclose(u, v, atol=1e-5)


@pytest.mark.parametrize("cell,layers", [("gru", 1), ("gru", 2), ("lstm", 2)])
def test_unpacked_bidirectional_rnn_equals_torch_on_packed_sequences(cell, layers):
    torch.manual_seed(0)
    ref = (torch.nn.GRU if cell == "gru" else torch.nn.LSTM)(
        5, 4, num_layers=layers, batch_first=True, bidirectional=True
    )
    ours = BidirectionalRNN(cell, 5, 4, layers)
    with torch.no_grad():
        for layer in range(layers):
            for direction, suffix in ((ours.fwd, ""), (ours.bwd, "_reverse")):
                for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
                    getattr(direction[layer], f"{name}_l0").copy_(getattr(ref, f"{name}_l{layer}{suffix}"))
    lengths = torch.tensor([7, 3, 5])
    x = torch.randn(3, 7, 5)
    x[1, 3:] = 100.0  # padding: must not reach any real step
    x[2, 5:] = -50.0
    packed = torch.nn.utils.rnn.pack_padded_sequence(x, lengths, batch_first=True, enforce_sorted=False)
    want, _ = torch.nn.utils.rnn.pad_packed_sequence(ref(packed)[0], batch_first=True, total_length=7)
    zeros = torch.zeros(2 * layers, 3, 4)
    got, _ = ours(x, lengths, zeros if cell == "gru" else (zeros, zeros.clone()))
    real = torch.arange(7)[None] < lengths[:, None]
    torch.testing.assert_close(got[real], want[real])
    np.testing.assert_array_equal(
        reverse_within_lengths(reverse_within_lengths(x, lengths), lengths).numpy(), x.numpy()
    )
    np.testing.assert_array_equal(reverse_within_lengths(x, lengths)[1, :3].numpy(), x[1, :3].flip(0).numpy())


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 2e-6)])
@pytest.mark.parametrize("start", ["zero", "given"])
def test_fast_gru_equals_torch_gru_in_value_and_gradient(dtype, tol, start):
    torch.manual_seed(0)
    rnn = torch.nn.GRU(5, 7, batch_first=True).to(dtype)
    x = torch.randn(3, 11, 5, dtype=dtype, requires_grad=True)
    h0 = torch.randn(1, 3, 7, dtype=dtype, requires_grad=True) if start == "given" else None
    w_out, w_final = torch.randn(3, 11, 7, dtype=dtype), torch.randn(1, 3, 7, dtype=dtype)
    leaves = [x, *rnn.parameters()] + ([h0] if h0 is not None else [])

    def run(f):
        out, hn = f(x, h0)
        return [out, hn, *torch.autograd.grad((out * w_out).sum() + (hn * w_final).sum(), leaves)]

    assert use_fast_gru(rnn, x)
    for want, got in zip(run(rnn), run(lambda x, h: gru(rnn, x, h))):
        torch.testing.assert_close(got, want, atol=tol, rtol=tol)


def test_fast_gru_runs_only_where_it_pays_and_the_encoder_trains_through_it(monkeypatch):
    rnn = torch.nn.GRU(4, 6, batch_first=True)
    x = torch.randn(2, 9, 4)
    assert use_fast_gru(rnn, x)
    with torch.no_grad():
        assert not use_fast_gru(rnn, x)  # inference: nn.GRU's C++ loop
    assert not use_fast_gru(rnn, torch.randn(MAX_FAST_ROWS + 1, 9, 4))
    assert not use_fast_gru(rnn, x[:, :1])
    assert not use_fast_gru(torch.nn.GRU(4, 6, num_layers=2, batch_first=True), x)
    assert not use_fast_gru(torch.nn.LSTM(4, 6, batch_first=True), x)
    calls = []
    monkeypatch.setattr(
        torch.nn.GRU, "forward", lambda self, *a: calls.append(a) or (_ for _ in ()).throw(AssertionError("nn.GRU ran"))
    )
    torch.manual_seed(0)
    enc = RecurrentEncoder(4, [5], 6)
    out, hn = enc(x)
    out.sum().backward()
    assert out.shape == (2, 9, 6) and hn.shape == (1, 2, 6) and not calls
    assert enc.rnn.weight_hh_l0.grad is not None and bool(enc.rnn.weight_hh_l0.grad.abs().sum() > 0)


def test_frozen_library_gets_no_gradient():
    m = small_model(freeze_library=True)
    loss = m(torch.randn(2, 4, 5)).action.pow(2).mean()
    loss.backward()
    assert all(p.grad is None for p in m.library.parameters())
    assert all(p.grad is not None for p in m.gap.parameters())


def test_training_batches_cover_every_step_once_with_windows():
    ds = two_primitive_dataset(10, seed=1)
    feats = ResolvedFeatures.resolve(
        __import__("trainers.core.data", fromlist=["feature_set"]).feature_set(ds.env_id, "observation"), ds.metadata
    )
    data = sequence_data(ds.episodes, feats, Normalizer.identity(feats.size), Normalizer.identity(2))
    batches = list(training_batches(data, 3, np.random.default_rng(0), window=7))
    assert sum(int(b.mask.sum()) for b in batches) == data.num_steps
    assert all(b.states.shape[1] <= 7 for b in batches)
    assert any(b.carry for b in batches) and not batches[0].carry


@pytest.fixture(scope="module")
def synthetic():
    return two_primitive_dataset(100, seed=0)


@pytest.fixture(scope="module")
def library(synthetic, tmp_path_factory):
    cfg = PretrainConfig(
        run_dir="", progress=False, features="observation", primitive_hidden=(64, 64), batch_size=64, epochs=30
    )
    lib, summary = pretrain_library(cfg, synthetic)
    path = tmp_path_factory.mktemp("lib") / "library.pt"
    lib.save(path)
    assert max(summary["test"]["primitive_mse"].values()) < 0.05
    return path


def pico_cfg(**kw):
    base = dict(epochs=150, batch_size=16, run_dir="", progress=False, hidden=64, encoder=(64,), lr=5e-3, patience=30)
    base.update(kw)
    return PicoConfig(**base)


def test_frozen_library_labels_recovered(synthetic, library):
    _, s = fit_pico(pico_cfg(library=str(library)), synthetic)
    assert s["test"]["label_accuracy"] > 0.93


def test_gap_primitive_discovered_with_hungarian_matching(synthetic, library):
    """One primitive removed, one random gap primitive added: labels recovered above 93%.

    (About 95% is measured; libraries that differ only in float rounding move it by about a point: the bar leaves room for that.)
    """
    _, s = fit_pico(pico_cfg(library=str(library), missing=("to_second",)), synthetic)
    t = s["test"]
    assert t["mapping"]["new_0"] == "to_second"
    assert t["hungarian_accuracy"] > 0.93 and t["label_accuracy"] > 0.93
    assert t["primitive_mse"]["to_second"] < 0.05


def test_same_seed_same_weights(synthetic, library):
    cfg = pico_cfg(library=str(library), missing=("to_first",), epochs=2)
    a, _ = fit_pico(cfg, synthetic)
    b, _ = fit_pico(cfg, synthetic)
    c, _ = fit_pico(dataclasses.replace(cfg, seed=1), synthetic)
    sa, sb, sc = a.model.state_dict(), b.model.state_dict(), c.model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_library_from_another_split_is_refused(synthetic, library):
    with pytest.raises(ValueError, match="different train split"):
        fit_pico(pico_cfg(library=str(library), split_seed=123, epochs=1), synthetic)


def test_bc_model_runs_with_the_shared_loop(synthetic):
    from trainers.methods.bc import BCConfig, fit_bc

    tm, s = fit_bc(
        BCConfig(
            epochs=3,
            batch_size=8,
            run_dir="",
            progress=False,
            features="observation",
            hidden=16,
            encoder=(16,),
            head=(32,),
        ),
        synthetic,
    )
    assert (
        isinstance(tm.model, GRUBCModel) and np.isfinite(s["test"]["action_mse"]) and "label_accuracy" not in s["test"]
    )


def test_mixture_loss_ignores_padding_and_scores_each_primitive():
    from trainers.methods.pico import mixture_mse

    lam = torch.tensor([[[1.0, 0.0], [0.5, 0.5], [0.3, 0.7]]])
    prim = torch.tensor([[[[1.0], [3.0]], [[0.0], [2.0]], [[9.0], [9.0]]]])
    target = torch.tensor([[[1.0], [1.0], [0.0]]])
    mask = torch.tensor([[True, True, False]])
    # step 0: primitive 0 exact -> 0; step 1: 0.5 * 1 + 0.5 * 1 = 1 (the blend would be exact); step 2 padded
    assert torch.allclose(mixture_mse(lam, prim, target, mask), torch.tensor(0.5))
    assert torch.allclose(masked_mse(blend_actions(lam, prim), target, mask), torch.tensor(0.0))


def test_nll_loss_is_a_soft_minimum_and_credits_the_primitive_that_fits():
    from trainers.methods.pico import mixture_nll

    prim = torch.tensor([[[[0.0, 0.0], [2.0, 2.0]], [[5.0, 5.0], [5.0, 5.0]]]], requires_grad=True)
    target = torch.tensor([[[2.0, 2.0], [0.0, 0.0]]])
    mask = torch.tensor([[True, False]])  # step 1 is padding
    logits = torch.log(torch.tensor([[[0.9, 0.1], [0.5, 0.5]]]))  # the metacontroller prefers the wrong primitive
    loss = mixture_nll(logits, prim, target, mask, sigma=0.1)
    # small sigma: about the smaller primitive error (primitive 1 is exact), plus the -log(0.1) prior cost
    assert abs(loss.item() - (-np.log(0.1)) * 2 * 0.1**2 / 2) < 1e-4
    loss.backward()
    g = prim.grad[0, 0].abs().sum(-1)
    assert float(g[1]) >= 0.0 and float(g[0]) < 1e-6  # the badly fitting primitive gets (almost) no gradient
    assert float(prim.grad[0, 1].abs().sum()) == 0.0  # padding gets none
    # a large sigma approaches the lambda-weighted squared error's first order: a finite loss that grows with it
    assert mixture_nll(logits, prim, target, mask, sigma=10.0).item() > loss.item()


def test_config_validates_loss_and_cell():
    with pytest.raises(ValueError, match="loss"):
        PicoConfig(loss="l1")
    with pytest.raises(ValueError, match="cell"):
        PicoConfig(cell="rnn")


@pytest.mark.parametrize("cell,slots", [("gru", None), ("lstm", None), ("gru", (2, 5)), ("lstm", (2, 5))])
def test_carried_state_continues_the_sequence_exactly(cell, slots):
    """What truncated BPTT and the policy rely on: two windows with the carried state = one pass."""
    m = small_model(cell=cell, slots=slots)
    x = torch.randn(3, 10, 5)
    with torch.no_grad():
        full = m(x)
        first = m(x[:, :4])
        second = m(x[:, 4:], None, first.state)
        step = m(x[:, 4:5], None, first.state)  # single-step fast path
    assert torch.allclose(torch.cat([first.action, second.action], 1), full.action, atol=1e-5)
    assert torch.allclose(step.action[:, 0], full.action[:, 4], atol=1e-5)
    assert torch.allclose(second.state, full.state, atol=1e-5)


def test_filter_by_noise_keeps_quiet_demos_and_names_levels():
    from trainers.core.loop import filter_by_noise

    ds = two_primitive_dataset(6, seed=2, noise=0.2)
    idx = np.arange(6)
    assert filter_by_noise(ds, idx, None).tolist() == idx.tolist()
    assert filter_by_noise(ds, idx, 0.25).tolist() == idx.tolist()
    with pytest.raises(ValueError, match="0.2"):
        filter_by_noise(ds, idx, 0.1)


def test_slot_metacontroller_is_equivariant_to_permuting_the_slots():
    """Permuting the per-primitive chunks of the state permutes lambda the same way (and changes nothing else)."""
    m = small_model(state_size=2 + 3 * 2, slots=(2, 8), encoder=[16], hidden=8)  # 3 slots of 2 features
    torch.nn.init.normal_(m.head.weight)
    x = torch.randn(2, 9, 8)
    perm = [2, 0, 1]
    xp = x.clone()
    xp[..., 2:] = x[..., 2:].reshape(2, 9, 3, 2)[..., perm, :].reshape(2, 9, 6)
    with torch.no_grad():
        lam, lam_p = m(x).lam, m(xp).lam
    assert torch.allclose(lam_p, lam[..., perm], atol=1e-6)
    assert not torch.allclose(lam_p, lam, atol=1e-3)  # the chunks matter
    assert m.initial_state(4).shape == (1, 4, 3 * 8)


def test_slot_metacontroller_checks_its_layout():
    with pytest.raises(ValueError, match="equal slots"):
        small_model(slots=(2, 4))  # 2 features cannot be split into 3 slots
    with pytest.raises(ValueError, match="metacontroller"):
        PicoConfig(metacontroller="deepsets")


def test_slot_range_of_the_dial_paper_state_and_the_auto_choice():
    from trainers.core.data import feature_set
    from trainers.methods.pico import _slot_range

    meta = {
        "obs_layout": [
            {"name": "joint_pos", "size": 9},
            {"name": "key_vectors", "size": 30},
            {"name": "joint_vel", "size": 9},
        ]
    }
    paper = ResolvedFeatures.resolve(feature_set("pico_gym/JacoDial-v0", "paper"), meta)
    assert paper.size == 39 and paper.slot_range == (9, 39)
    assert ResolvedFeatures.from_json(paper.to_json()) == paper
    digits = [str(k) for k in range(10)]
    assert _slot_range(PicoConfig(), paper, digits, digits) == [9, 39]
    assert _slot_range(PicoConfig(metacontroller="flat"), paper, digits, digits) is None
    gap = digits[1:] + ["new_0"]
    assert _slot_range(PicoConfig(), paper, gap, digits) is None  # auto: gap discovery falls back to flat
    with pytest.raises(ValueError, match="pairs slot k"):
        _slot_range(PicoConfig(metacontroller="slots"), paper, gap, digits)
    husky = ResolvedFeatures("paper", (("observation", 0, 5, "observation"),))
    with pytest.raises(ValueError, match="slot field"):
        _slot_range(PicoConfig(metacontroller="slots"), husky, ["a"], ["a"])


def test_refit_retrains_only_the_gap_primitive_on_its_assigned_steps(synthetic, library):
    """The M-step after a short fit: metacontroller and library unchanged, the gap primitive fits better."""
    cfg = pico_cfg(library=str(library), missing=("to_second",), epochs=15)
    before, s0 = fit_pico(cfg, synthetic)
    after, s1 = fit_pico(dataclasses.replace(cfg, refit_epochs=20), synthetic)
    sb, sa = before.model.state_dict(), after.model.state_dict()
    fixed = [k for k in sb if not k.startswith("gap.")]
    assert fixed and all(torch.equal(sb[k], sa[k]) for k in fixed)
    assert not all(torch.equal(sb[k], sa[k]) for k in sb if k.startswith("gap."))
    assert s1["after"]["assigned_steps"]["new_0"] > 0 and "after" not in s0
    assert s1["test"]["primitive_mse"]["to_second"] < s0["test"]["primitive_mse"]["to_second"]
    assert s1["test"]["label_accuracy"] == s0["test"]["label_accuracy"]  # labels come from the fixed metacontroller
    with pytest.raises(ValueError, match="--refit-epochs"):
        PicoConfig(refit_epochs=-1)


def test_feature_field_indices_follow_the_layout_and_name_bad_fields():
    from trainers.core.data import feature_field_indices

    meta = {"obs_layout": [{"name": "a", "size": 2}, {"name": "b", "size": 3}, {"name": "c", "size": 1}]}
    whole = ResolvedFeatures("all", (("observation", 0, 6, "observation"), ("desired_goal", 0, 3, "desired_goal")))
    assert feature_field_indices(whole, meta, ["b"]) == [2, 3, 4]
    assert feature_field_indices(whole, meta, ["c", "a"]) == [5, 0, 1]
    picked = ResolvedFeatures("picked", (("observation", 5, 6, "c"), ("observation", 2, 5, "b")))
    assert feature_field_indices(picked, meta, ["b"]) == [1, 2, 3]
    with pytest.raises(KeyError, match="unknown observation field 'zz'"):
        feature_field_indices(whole, meta, ["zz"])
    with pytest.raises(KeyError, match="not part of feature set 'picked'"):
        feature_field_indices(picked, meta, ["a"])


def test_meta_excluded_fields_reach_the_primitives_but_not_the_metacontroller():
    m = small_model(meta_inputs=[0, 1, 3])
    x = torch.randn(2, 6, 5)
    y = x.clone()
    y[..., [2, 4]] += 5.0  # change only the hidden features
    a, b = m(x), m(y)
    assert torch.equal(a.lam, b.lam)
    assert not torch.allclose(a.primitive_actions, b.primitive_actions)
    assert set(m.state_dict()) == set(small_model().state_dict())  # the index is not a persistent buffer
    assert m.metacontroller.encoder[0].weight.shape[1] == 3
    with pytest.raises(ValueError, match="flat metacontroller"):
        small_model(meta_inputs=[0, 1], slots=(2, 5))
    with pytest.raises(ValueError, match="indices into the 5-D state"):
        small_model(meta_inputs=[7])


def test_meta_exclude_fit_round_trips_through_a_checkpoint(synthetic, library, tmp_path):
    from trainers.core.checkpoint import TrainedModel

    cfg = pico_cfg(library=str(library), meta_exclude=("first_target", "to_first"), epochs=2)
    trained, _ = fit_pico(cfg, synthetic)
    assert trained.model.meta_inputs == [0, 1, 4, 5, 8, 9]
    trained.save(tmp_path / "m.pt")
    back = TrainedModel.load(tmp_path / "m.pt")
    x = torch.randn(3, 5, 10)
    assert torch.equal(back.model(x).lam, trained.model(x).lam)
    with pytest.raises(ValueError, match="hides every feature"):
        fit_pico(
            pico_cfg(
                library=str(library), meta_exclude=tuple(f["name"] for f in synthetic.metadata["obs_layout"]), epochs=1
            ),
            synthetic,
        )


def test_husky_control_features_hide_the_command_traces_from_the_metacontroller_only():
    import dataclasses as dc

    from pico_gym.envs.husky_ur5 import HuskyUR5ReachGraspLiftEnv
    from pico_gym.envs.husky_ur5_task import COMMAND_TRACES as HUSKY_COMMAND_TRACES
    from trainers.core.data import feature_field_indices, feature_set
    from trainers.methods.pico import _meta_inputs

    meta = {"obs_layout": [dc.asdict(f) for f in HuskyUR5ReachGraspLiftEnv.obs_layout.fields]}
    husky = "pico_gym/HuskyUR5ReachGraspLift-v0"
    paper = ResolvedFeatures.resolve(feature_set(husky, "paper"), meta, goal_size=3)
    control = ResolvedFeatures.resolve(feature_set(husky, "control"), meta, goal_size=3)
    assert control.parts == paper.parts and paper.meta_exclude == ()  # the primitives' input is the same
    assert control.meta_exclude == HUSKY_COMMAND_TRACES
    assert ResolvedFeatures.from_json(control.to_json()) == control
    keep = _meta_inputs(control, meta, control.meta_exclude)
    hidden = feature_field_indices(control, meta, HUSKY_COMMAND_TRACES)
    assert len(hidden) == 1 + 1 + 6 + 6 and len(keep) == control.size - len(hidden) and not set(keep) & set(hidden)
    # the gripper opening itself (a physical quantity, needed to see the grasp close) stays visible
    assert set(feature_field_indices(control, meta, ["gripper_opening"])) <= set(keep)
    # control-grip: the same state; of the traces, the metacontroller sees the filtered gripper command (the grasp timer) only
    grip = ResolvedFeatures.resolve(feature_set(husky, "control-grip"), meta, goal_size=3)
    assert grip.parts == paper.parts and set(grip.meta_exclude) == set(HUSKY_COMMAND_TRACES) - {"gripper_target"}
    keep_grip = _meta_inputs(grip, meta, grip.meta_exclude)
    assert (
        set(keep_grip) - set(keep) == set(feature_field_indices(grip, meta, ["gripper_target"]))
        and len(keep_grip) == len(keep) + 1
    )


@pytest.mark.parametrize(
    "cell,slots,change", [("gru", None, False), ("lstm", None, True), ("gru", (2, 5), True), ("lstm", (2, 5), False)]
)
def test_motion_evidence_carries_the_previous_steps_across_windows_and_steps(cell, slots, change):
    """With evidence the carried state also holds s_{t-1} (and s_{t-2}): windows and single steps equal one full pass."""
    m = small_model(cell=cell, slots=slots, evidence=True, evidence_change=change)
    torch.manual_seed(2)
    m.inverse_dynamics.normal_()
    torch.nn.init.normal_(m.head.weight)
    x = torch.randn(3, 10, 5)
    with torch.no_grad():
        full = m(x)
        first = m(x[:, :4])
        second = m(x[:, 4:], None, first.state)
        state, steps = m.initial_state(3), []
        for t in range(10):
            out = m(x[:, t : t + 1], None, state)
            state = out.state
            steps.append(out.lam)
    assert torch.allclose(torch.cat([first.lam, second.lam], 1), full.lam, atol=1e-5)
    assert torch.allclose(torch.cat(steps, 1), full.lam, atol=1e-5)
    assert torch.allclose(second.state, full.state, atol=1e-5)
    # the evidence is an input: other inverse dynamics, other lambda; the first step has none
    with torch.no_grad():
        m.inverse_dynamics.mul_(-1.0)
        flipped = m(x)
        L = 2 if change else 1
        r, _ = m.motion_residuals(x, torch.zeros(3, L, 5), torch.zeros(3, L))
    assert not torch.allclose(flipped.lam[:, 1:], full.lam[:, 1:], atol=1e-4)
    assert torch.allclose(flipped.lam[:, 0], full.lam[:, 0])
    assert torch.equal(r[:, 0], torch.zeros_like(r[:, 0]))
    assert r.shape == (3, 10, 3, 6 if change else 3)
    if change:  # the change needs two previous steps: zero at t = 1, equal to r_t - r_{t-1} after
        assert torch.equal(r[:, 1, :, 3:], torch.zeros_like(r[:, 1, :, 3:]))
        assert torch.allclose(r[:, 2:, :, 3:], r[:, 2:, :, :3] - r[:, 1:-1, :, :3])


def test_motion_evidence_residual_is_zero_for_the_primitive_that_moved_the_state():
    """r_t[k] = a~_{t-1} - pi_k(s_{t-1}): zero for the primitive whose action the inverse dynamics recovers."""
    m = small_model(evidence=True)
    # inverse dynamics: a~ = first 3 dims of (s_t - s_{t-1})
    with torch.no_grad():
        m.inverse_dynamics.zero_()
        m.inverse_dynamics[:3, :3] = torch.eye(3)
        x0 = torch.randn(1, 1, 5)
        a0 = m.primitive_actions(x0)[0, 0, 1]  # primitive "b" at s_0
        x1 = x0.clone()
        x1[..., :3] += a0
        r, _ = m.motion_residuals(torch.cat([x0, x1], 1), torch.zeros(1, 1, 5), torch.zeros(1, 1))
    assert torch.allclose(r[0, 1, 1], torch.zeros(3), atol=1e-5)
    assert r[0, 1, 0].abs().max() > 1e-3


def test_inverse_dynamics_fit_recovers_the_executed_actions(synthetic):
    """The synthetic point moves by step * executed action: the linear fit explains the executed actions."""
    from trainers.core.data import fit_state_normalizer, resolve_features
    from trainers.methods.pico import fit_inverse_dynamics

    noisy = two_primitive_dataset(20, seed=3, noise=0.3)
    feats = resolve_features(noisy, "observation")
    eps = noisy.episodes
    s_norm = fit_state_normalizer(feats, eps)
    a_norm = Normalizer.fit([e.executed_actions for e in eps])
    w = fit_inverse_dynamics(eps, feats, s_norm, a_norm)
    e = eps[0]
    s = s_norm.normalize(feats.extract(e.observations))
    pred = np.concatenate([s[1:] - s[:-1], s[:-1], np.ones((len(s) - 1, 1))], 1) @ w
    target = a_norm.normalize(e.executed_actions[:-1])
    assert np.abs(pred - target).max() < 0.05
    clean = a_norm.normalize(e.actions[:-1])
    assert np.abs(clean - target).max() > 0.3  # the noise is there: the fit follows the executed action


def test_motion_evidence_fit_round_trips_through_a_checkpoint(synthetic, library, tmp_path):
    from trainers.core.checkpoint import TrainedModel

    trained, _ = fit_pico(pico_cfg(library=str(library), motion_evidence=True, epochs=2), synthetic)
    w = trained.model.inverse_dynamics
    assert w.abs().sum() > 0  # fitted, not left at zero
    trained.save(tmp_path / "m.pt")
    back = TrainedModel.load(tmp_path / "m.pt")
    assert back.model.evidence and torch.equal(back.model.inverse_dynamics, w)
    x = torch.randn(3, 5, 10)
    assert torch.equal(back.model(x).lam, trained.model(x).lam)


def test_stacked_mlp_with_per_network_inputs_reads_only_its_inputs():
    torch.manual_seed(0)
    rows = [[0, 1, 4], [0, 1, 2], [3, 2, 0]]
    net = StackedMLP(3, 5, [6], 2, inputs=rows)
    x = torch.randn(4, 7, 5)
    y = net(x)
    for k, row in enumerate(rows):
        ref = torch.relu(x[..., row] @ net.weights[0][k] + net.biases[0][k]) @ net.weights[1][k] + net.biases[1][k]
        assert torch.allclose(y[..., k, :], ref, atol=1e-5)
    sel = net.select([2, 0])
    assert sel.inputs == [rows[2], rows[0]] and torch.allclose(sel(x), y[..., [2, 0], :], atol=1e-6)
    with pytest.raises(ValueError, match="same number of indices"):
        StackedMLP(2, 5, [6], 2, inputs=[[0, 1], [2]])
    with pytest.raises(ValueError, match="same number of indices"):
        StackedMLP(1, 5, [6], 2, inputs=[[0, 5]])


def test_slot_primitive_inputs_need_a_slot_field():
    from trainers.methods.library import slot_inputs

    with pytest.raises(ValueError, match="--primitive-inputs"):
        PretrainConfig(primitive_inputs="digits")
    with pytest.raises(ValueError, match="slot field"):
        slot_inputs(ResolvedFeatures("paper", (("observation", 0, 5, "observation"),)), 2)


def test_dial_control_slots_set_gives_each_slot_primitive_its_own_key_and_the_task():
    from trainers.core.data import feature_set
    from trainers.methods.library import slot_inputs

    meta = {
        "obs_layout": [
            {"name": "joint_pos", "size": 9},
            {"name": "key_vectors", "size": 30},
            {"name": "joint_vel", "size": 9},
        ]
    }
    fs = ResolvedFeatures.resolve(feature_set("pico_gym/JacoDial-v0", "control-slots"), meta, goal_size=40)
    plain = ResolvedFeatures.resolve(feature_set("pico_gym/JacoDial-v0", "control"), meta, goal_size=40)
    assert fs.parts == plain.parts and fs.slot_range == (9, 39) and plain.slot_range is None
    rows = slot_inputs(fs, 10)
    shared = list(range(9)) + list(range(39, fs.size))  # joint angles, then the task and its progress
    assert rows[3] == shared + [18, 19, 20] and all(len(r) == len(shared) + 3 for r in rows)


def test_dial_closed_loop_metacontroller_reads_only_the_task_and_its_progress():
    """The dial-closed-loop preset hides where the arm is (joint angles, key vectors) from the metacontroller: in closed
    loop a label that follows the fingertip picks the key the arm drifts to (the reason for the dial-closed-loop preset, docs/methods.md)."""
    import dataclasses as dc

    from pico_gym.envs.jaco_dial import JacoDialEnv
    from trainers.core.data import feature_field_indices, feature_set
    from trainers.experiments.presets import get_preset
    from trainers.methods.pico import _meta_inputs

    dial = "pico_gym/JacoDial-v0"
    fit = get_preset("dial-closed-loop").fit
    meta = {"obs_layout": [dc.asdict(f) for f in JacoDialEnv.obs_layout.fields]}
    features = ResolvedFeatures.resolve(feature_set(dial, fit["features"]), meta, goal_size=40)
    keep = _meta_inputs(features, meta, fit["meta_exclude"])
    arm = feature_field_indices(features, meta, ["joint_pos", "key_vectors"])
    assert len(keep) == 2 * 40 and len(arm) == 9 + 30 and sorted(keep + arm) == list(range(features.size))
    assert keep == list(range(39, 119))  # desired_goal and achieved_goal, after the 39-D state


@pytest.mark.parametrize("evidence", [False, True], ids=["plain", "motion evidence"])
def test_cached_frozen_library_actions_equal_the_live_ones_in_value_and_gradient(evidence):
    """The frozen library's cached actions (step_cache, padded into Batch.cached) give the outputs and gradients of running it,
    windows with carried previous steps included."""
    m = small_model(evidence=evidence, freeze_library=True)
    if evidence:
        torch.manual_seed(3)
        m.inverse_dynamics.normal_()
    rng = np.random.default_rng(0)
    states = [rng.normal(size=(n, 5)).astype(np.float32) for n in (9, 4, 7)]
    seq = SequenceData(
        states,
        [rng.normal(size=(len(s), 3)).astype(np.float32) for s in states],
        [np.zeros(len(s), np.int64) for s in states],
    )
    cache = m.step_cache(seq.states)
    assert [c.shape for c in cache["library_actions"]] == [(9, 2, 3), (4, 2, 3), (7, 2, 3)]
    seq.cached.update(cache)
    results = []
    for use_cache in (True, False):
        m.zero_grad()
        total, state = 0.0, None
        for start in (0, 3, 6):  # three windows, the state (and the previous steps) carried
            b = pad_batch(seq, [0, 1, 2], start, start + 3)
            assert b.cached["library_actions"].shape == (3, 3, 2, 3)
            out = m(b.states, b.mask, state, library_actions=b.cached["library_actions"] if use_cache else None)
            state = out.state
            total = total + masked_mse(out.action, b.actions, b.mask)
        total.backward()
        results.append((float(total.detach()), [p.grad.clone() for p in m.parameters() if p.requires_grad]))
    (cached_loss, cached_grads), (live_loss, live_grads) = results
    assert cached_loss == pytest.approx(live_loss, rel=1e-6)
    assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(cached_grads, live_grads))
    # a library that trains (or none) is never cached
    assert small_model(freeze_library=False).step_cache(seq.states) == {}
    assert small_model(library_names=[]).step_cache(seq.states) == {}


def test_fit_with_the_cached_library_equals_the_fit_without(synthetic, library, monkeypatch):
    """The cache changes the cost, not the result: the same weights and test metrics to float rounding."""
    cfg = pico_cfg(library=str(library), missing=("to_first",), epochs=3)
    fast, s_fast = fit_pico(cfg, synthetic)
    monkeypatch.setattr(PicoModel, "step_cache", lambda self, states: {})
    slow, s_slow = fit_pico(cfg, synthetic)
    a, b = fast.model.state_dict(), slow.model.state_dict()
    assert all(torch.allclose(a[k], b[k], atol=1e-5) for k in a)
    assert s_fast["test"]["action_mse"] == pytest.approx(s_slow["test"]["action_mse"], rel=1e-4)
    assert s_fast["test"]["label_accuracy"] == pytest.approx(s_slow["test"]["label_accuracy"], abs=0.01)


def test_every_epoch_records_where_its_time_went(synthetic, library, tmp_path):
    """metrics.jsonl: each epoch's seconds in batching, loss, backward, optimizer step and validation (trainers.core.loop.PHASES)."""
    import json

    from trainers.core.loop import PHASES

    fit_pico(
        pico_cfg(library=str(library), missing=("to_first",), epochs=2, run_dir=str(tmp_path), name="r"), synthetic
    )
    records = [json.loads(line) for line in (tmp_path / "r" / "metrics.jsonl").read_text().splitlines()]
    assert len(records) == 2
    for rec in records:
        assert all(isinstance(rec[k], float) and rec[k] >= 0.0 for k in PHASES)
        assert rec["loss_s"] > 0 and rec["backward_s"] > 0 and rec["step_s"] > 0  # the gap primitive trains
        training = rec["batch_s"] + rec["loss_s"] + rec["backward_s"] + rec["step_s"]
        assert training <= rec["epoch_s"] + 1e-6 and training >= 0.5 * rec["epoch_s"]
