"""The method registry and every registered method: end to end through the CLI, determinism, checkpoints, TACO's policy."""

import dataclasses
import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from synthetic import two_primitive_dataset

import pico_gym
from pico_gym import datasets
from trainers.cli import main
from trainers.core.checkpoint import TrainedModel
from trainers.core.closed_loop import evaluate_closed_loop
from trainers.core.config import TrainConfig
from trainers.core.data import label_sketch
from trainers.core.evaluation import predict_episodes
from trainers.core.model import PolicyModel, StepModel
from trainers.core.policy import TrainedPolicy
from trainers.core.registry import METHODS, get_method
from trainers.methods.ctc import CTCConfig, fit_ctc
from trainers.methods.taco import TacoConfig, TacoModel, fit_taco

torch.set_num_threads(1)

FIT_METHODS = [name for name, spec in METHODS.items() if spec.command is None]
DIAL = "pico_gym/JacoDial-v0"
SMALL = {
    "taco": {"hidden": (32, 32), "rnn_encoder": (16,), "rnn_hidden": 16},
    "ctc": {
        "hidden": (32, 32),
        "rnn_encoder": (16,),
        "rnn_hidden": 16,
        "rnn_head": (16,),
        "primitive_hidden": (32,),
        "bc_epochs": 2,
    },
}


@pytest.fixture(scope="module")
def synthetic():
    return two_primitive_dataset(16, seed=5)


@pytest.fixture(scope="module")
def dial_data():
    return datasets.collect(DIAL, episodes=4, seed=0, progress=False)


def test_registry_entries_resolve():
    for name, spec in METHODS.items():
        assert dataclasses.is_dataclass(spec.config_class) and issubclass(spec.config_class, TrainConfig), name
        assert callable(spec.fit_function), name
        fields = {f.name for f in dataclasses.fields(spec.config_class)}
        assert set(dict(spec.fixed)) <= fields, name
        assert issubclass(spec.model_class, torch.nn.Module), name
        # every network that trains on demos declares what it can do (trainers.core.model); the library is a bank of MLPs
        assert issubclass(spec.model_class, StepModel) or spec.command == "pretrain", name
    acting = {n for n, s in METHODS.items() if issubclass(s.model_class, PolicyModel)}
    assert acting == {"pico", "taco-mlp", "taco-rnn", "bc", "ompn"}
    with pytest.raises(KeyError, match="registered methods"):
        get_method("tacoo")


@pytest.mark.parametrize("method", FIT_METHODS)
def test_every_method_trains_and_evaluates_through_the_cli(method, synthetic, tmp_path, capsys):
    data = tmp_path / "syn.npz"
    datasets.save(synthetic, data)
    runs = tmp_path / "runs"
    assert (
        main(
            [
                "fit",
                str(data),
                "--method",
                method,
                "--epochs",
                "2",
                "--name",
                "m",
                "--run-dir",
                str(runs),
                "--no-progress",
            ]
        )
        == 0
    )
    assert main(["eval", str(runs / "m"), "--json", str(tmp_path / "m.json")]) == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert math.isfinite(m["action_mse"]) and m["steps"] == sum(e.length for e in synthetic.split("test"))
    if method != "bc":  # every method but plain BC labels the steps
        assert 0.0 <= m["label_accuracy"] <= 1.0 and 0.0 <= m["boundary_f1"]["f1"] <= 1.0
    saved = json.loads((runs / "m" / "config.json").read_text())
    for key, value in get_method(method).fixed:
        assert saved[key] == value
    capsys.readouterr()


def test_a_variant_preset_cannot_be_overridden(synthetic, tmp_path, capsys):
    data = tmp_path / "syn.npz"
    datasets.save(synthetic, data)
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"network": "rnn", "epochs": 1}))
    # a config file that sets taco-mlp's defining network otherwise is refused, naming the option, before any work
    assert (
        main(
            [
                "fit",
                str(data),
                "--method",
                "taco-mlp",
                "--config",
                str(cfg),
                "--name",
                "t",
                "--run-dir",
                str(tmp_path / "r"),
                "--no-progress",
            ]
        )
        == 2
    )
    assert "--network: this method fixes network='mlp'" in capsys.readouterr().err and not (tmp_path / "r").exists()
    cfg.write_text(json.dumps({"network": "mlp", "epochs": 1}))  # saying the same is fine
    assert (
        main(
            [
                "fit",
                str(data),
                "--method",
                "taco-mlp",
                "--config",
                str(cfg),
                "--name",
                "t",
                "--run-dir",
                str(tmp_path / "r"),
                "--no-progress",
            ]
        )
        == 0
    )
    assert json.loads((tmp_path / "r" / "t" / "config.json").read_text())["network"] == "mlp"
    with pytest.raises(SystemExit):  # not an option of the variant
        main(["fit", str(data), "--method", "taco-mlp", "--network", "rnn"])
    capsys.readouterr()


def _fit(kind: str, network: str, data, **kw):
    cfg_cls, fit = (TacoConfig, fit_taco) if kind == "taco" else (CTCConfig, fit_ctc)
    base = dict(epochs=2, run_dir="", progress=False, network=network, **SMALL[kind])
    base.update(kw)
    return fit(cfg_cls(**base), data)


@pytest.mark.parametrize("kind,network", [("taco", "mlp"), ("taco", "rnn"), ("ctc", "mlp"), ("ctc", "rnn")])
def test_same_seed_gives_the_same_model_and_checkpoints_round_trip(kind, network, synthetic, tmp_path):
    a, sa = _fit(kind, network, synthetic, seed=3)
    b, sb = _fit(kind, network, synthetic, seed=3)
    assert all(torch.equal(v, b.model.state_dict()[k]) for k, v in a.model.state_dict().items())
    assert sa["test"]["label_accuracy"] == sb["test"]["label_accuracy"]
    loaded = TrainedModel.load(a.save(tmp_path / "m.pt"))
    assert loaded.method == f"{kind}-{network}"
    eps = synthetic.split("test")
    for p, q in zip(predict_episodes(a, eps), predict_episodes(loaded, eps)):
        assert np.array_equal(p["action"], q["action"]) and np.array_equal(p["lam"], q["lam"])


def test_taco_learns_the_synthetic_segmentation():
    data = two_primitive_dataset(30, seed=1)
    _, s = fit_taco(TacoConfig(epochs=12, run_dir="", progress=False, seed=0), data)
    assert s["test"]["label_accuracy"] > 0.9
    assert all(math.isfinite(r["train_loss"]) for r in s["history"])


def test_ctc_segments_follow_the_sketch(synthetic):
    trained, s = _fit("ctc", "mlp", synthetic)
    for p, e in zip(predict_episodes(trained, synthetic.split("test")), synthetic.split("test")):
        labels = p["lam"].argmax(-1)
        assert np.array_equal(label_sketch(labels), label_sketch(e.primitives))  # every sketch entry, in order
    assert set(s["after"]["segment_steps"]) == set(synthetic.primitive_names)


def test_window_is_rejected_for_whole_episode_methods():
    with pytest.raises(ValueError, match="window"):
        TacoConfig(window=50)
    with pytest.raises(ValueError, match="window"):
        CTCConfig(window=50)
    with pytest.raises(ValueError, match="network"):
        TacoConfig(network="transformer")


def _taco_with_stops(stop_bias):
    """A 3-primitive TACO model whose stop logits are the constants ``stop_bias`` and means the primitive index."""
    m = TacoModel(4, 2, ["a", "b", "c"], hidden=(8,))
    with torch.no_grad():
        m.policies.weights[-1].zero_()
        m.policies.biases[-1].zero_()
        m.policies.biases[-1][:, 0] = torch.arange(3.0)  # action dim 0 = the acting primitive's index
        m.stops.weights[-1].zero_()
        m.stops.biases[-1][:, 0] = torch.tensor(stop_bias)
    return m.eval()


@pytest.mark.parametrize("mode", ["median", "threshold"])
def test_taco_policy_runs_a_sub_policy_until_it_stops_then_advances(mode):
    x = torch.zeros(2, 4)
    sketch = torch.tensor([[0, 1, 2], [2, 1, 0]])
    m = _taco_with_stops([-5.0, 5.0, -5.0])  # a never stops, b stops at once, c never stops
    state = m.initial_state(2)
    acting = []
    for _ in range(3):
        a, state, lam = m.act(x, state, mode, sketch)
        acting.append(a[:, 0].round().long().tolist())
        assert torch.equal(lam.argmax(-1), a[:, 0].round().long())
    assert acting == [[0, 2], [0, 2], [0, 2]]  # neither a nor c stops
    m = _taco_with_stops([5.0, -5.0, 5.0])
    state = m.initial_state(2)
    acting = []
    for _ in range(3):
        a, state, _ = m.act(x, state, mode, sketch)
        acting.append(a[:, 0].round().long().tolist())
    # one advance per step at most; b then holds; the last position never advances
    assert acting == [[1, 1], [1, 1], [1, 1]]
    m = _taco_with_stops([5.0, 5.0, 5.0])  # every sub-policy stops at once: one position per step, then the last holds
    state = m.initial_state(1)
    acting = []
    for _ in range(4):
        a, state, _ = m.act(x[:1], state, mode, sketch[:1])
        acting.append(int(a[0, 0].round()))
    assert acting == [1, 2, 2, 2]


def test_taco_median_mode_stops_where_the_hazard_adds_up_to_one_half():
    # p = sigmoid(-3) = 0.047 per step: threshold mode never stops; the median of the geometric
    # stopping time is the first n with 1 - (1 - p)^n >= 1/2, n = ceil(log 0.5 / log(1 - p)) = 15
    x, sketch = torch.zeros(1, 4), torch.tensor([[0, 1, 2]])
    p = 1 / (1 + math.exp(3.0))
    n = math.ceil(math.log(0.5) / math.log(1 - p))
    for mode, expected in (("median", [0] * (n - 1) + [1] * (40 - n + 1)), ("threshold", [0] * 40)):
        m = _taco_with_stops([-3.0, -30.0, -30.0])
        state, acting = m.initial_state(1), []
        for _ in range(40):
            a, state, _ = m.act(x, state, mode, sketch)
            acting.append(int(a[0, 0].round()))
        assert acting == expected, mode


def test_taco_closed_loop_on_the_dial_reads_the_sketch_from_the_env(dial_data, tmp_path, capsys):
    trained, _ = fit_taco(TacoConfig(epochs=1, run_dir="", progress=False, hidden=(32,)), dial_data)
    policy = TrainedPolicy(trained)
    assert policy.mode == "median"
    env = gym.make(DIAL)
    obs, _ = env.reset(seed=7)
    assert pico_gym.task_sketch(DIAL, obs).tolist() == list(env.unwrapped.task)
    state = None
    for t in range(5):
        action, state = policy.predict(obs, state, np.array([t == 0]))
        assert action.shape == env.action_space.shape and np.all(np.abs(action) <= 1)
        assert policy.last_lambda.argmax() == env.unwrapped.task[int(state[0, 0, -2])]
        obs, *_ = env.step(action)
    # episode_start resets the sketch position
    state[..., -2] = 3.0
    policy.predict(obs, state, np.array([True]))
    assert policy.last_lambda.argmax() in (env.unwrapped.task[0], env.unwrapped.task[1])
    r = evaluate_closed_loop(policy, episodes=2, n_envs=2, seed=1)
    assert r["episodes"] == 2 and 0.0 <= r["success_rate"] <= 1.0
    run = tmp_path / "taco"
    trained.save(run / "best.pt")
    assert main(["rollout", str(run), "--episodes", "1"]) == 0
    assert "(median)" in capsys.readouterr().out
    assert main(["rollout", str(run), "--episodes", "1", "--mode", "threshold"]) == 0
    assert main(["rollout", str(run), "--episodes", "1", "--mode", "blend"]) == 2  # not a TACO mode
    assert "policy modes" in capsys.readouterr().err
    env.close()


def test_taco_rnn_trains_without_nan_on_the_dial(dial_data):
    _, s = fit_taco(
        TacoConfig(epochs=2, run_dir="", progress=False, network="rnn", hidden=(32,), rnn_hidden=16, rnn_encoder=(16,)),
        dial_data,
    )
    assert all(math.isfinite(r["train_loss"]) and math.isfinite(r["val_loss"]) for r in s["history"])
    assert math.isfinite(s["test"]["action_mse"])


def test_ctc_is_not_a_policy(synthetic):
    trained, _ = _fit("ctc", "mlp", synthetic, epochs=1)
    with pytest.raises(ValueError, match="not a policy|bidirectional"):
        TrainedPolicy(trained)


def test_forward_selected_equals_the_gathered_full_forward():
    from trainers.core.nets import StackedMLP

    net = StackedMLP(5, 6, (7, 8), 3)
    x = torch.randn(2, 4, 6)
    which = torch.tensor([[4, 0, 4], [1, 2, 3]])
    full = net(x)
    sel = net.forward_selected(x, which)
    assert sel.shape == (2, 4, 3, 3)
    for b in range(2):
        for k in range(3):
            assert torch.allclose(sel[b, :, k], full[b, :, which[b, k]], atol=1e-6)


@pytest.mark.parametrize("kind,network", [("taco", "mlp"), ("ctc", "rnn")])
def test_validation_loss_from_the_prediction_pass_equals_the_training_loss_on_the_validation_demos(
    kind, network, synthetic
):
    """TACO and CTC validate with one pass: the prediction's per-demo log-likelihood gives ``val_loss``."""
    from trainers.core.data import sequence_data, training_batches
    from trainers.core.evaluation import predict_sequences
    from trainers.methods.ctc import ctc_loss
    from trainers.methods.taco import taco_loss

    trained, s = _fit(kind, network, synthetic, seed=1)
    eps = synthetic.split("test")
    data = sequence_data(eps, trained.features, trained.state_norm, trained.action_norm)
    preds = predict_sequences(trained.model, data, batch_size=3)
    one_pass = -sum(p["log_likelihood"] for p in preds) / data.num_steps
    total = steps = 0.0
    with torch.no_grad():
        for b in training_batches(data, 3, np.random.default_rng(0)):
            loss, _ = (taco_loss if kind == "taco" else ctc_loss)(trained.model, b, None)
            total, steps = total + float(loss) * float(b.mask.sum()), steps + float(b.mask.sum())
    assert math.isfinite(one_pass) and one_pass == pytest.approx(total / steps, rel=1e-5)
    assert all(math.isfinite(r["val_loss"]) for r in s["history"])
