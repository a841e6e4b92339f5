"""Checkpoints (round trip, corruption, resume) and TrainedPolicy (predict semantics, evaluate_policy on the real envs)."""

import numpy as np
import pytest
import torch
from synthetic import two_primitive_dataset

from trainers.core.checkpoint import CheckpointError, TrainedModel
from trainers.core.evaluation import predict_episodes
from trainers.core.policy import TrainedPolicy
from trainers.methods.pico import PicoConfig, fit_pico

torch.set_num_threads(1)


def tiny_cfg(**kw):
    base = dict(
        epochs=3,
        batch_size=8,
        run_dir="",
        progress=False,
        hidden=16,
        encoder=(16,),
        primitive_hidden=(32,),
        features="observation",
    )
    base.update(kw)
    return PicoConfig(**base)


@pytest.fixture(scope="module")
def synthetic():
    return two_primitive_dataset(20, seed=3)


@pytest.fixture(scope="module")
def trained(synthetic):
    return fit_pico(tiny_cfg(), synthetic)[0]


def test_checkpoint_round_trip_gives_identical_predictions(trained, synthetic, tmp_path):
    path = trained.save(tmp_path / "m.pt")
    loaded = TrainedModel.load(path)
    eps = synthetic.split("test")
    for p, q in zip(predict_episodes(trained, eps), predict_episodes(loaded, eps)):
        assert np.array_equal(p["action"], q["action"]) and np.array_equal(p["lam"], q["lam"])
    assert loaded.primitive_names == trained.primitive_names and loaded.features == trained.features


def test_corrupted_checkpoint_gives_clear_error(trained, tmp_path):
    path = trained.save(tmp_path / "m.pt")
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match="m.pt"):
        TrainedModel.load(path)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="junk.pt"):
        TrainedModel.load(tmp_path / "junk.pt")
    with pytest.raises(CheckpointError, match="not found"):
        TrainedModel.load(tmp_path / "missing.pt")


def test_killed_run_resumes_to_the_same_weights(synthetic, tmp_path):
    full, _ = fit_pico(tiny_cfg(epochs=4, run_dir=str(tmp_path), name="full", patience=100), synthetic)
    fit_pico(tiny_cfg(epochs=2, run_dir=str(tmp_path), name="part", patience=100), synthetic)
    with pytest.raises(FileExistsError):
        fit_pico(tiny_cfg(epochs=4, run_dir=str(tmp_path), name="part"), synthetic)
    resumed, s = fit_pico(tiny_cfg(epochs=4, run_dir=str(tmp_path), name="part", patience=100, resume=True), synthetic)
    assert s["epochs_run"] == 2
    a, b = full.model.state_dict(), resumed.model.state_dict()
    assert all(torch.allclose(a[k], b[k]) for k in a)
    assert (tmp_path / "part" / "config.json").is_file() and len(
        (tmp_path / "part" / "metrics.jsonl").read_text().splitlines()
    ) == 4


def check_step_by_step_matches_whole_sequence(trained, eps, mode):
    """Two "envs" run two demos side by side (the shorter restarts at its first step): predict == offline pass."""
    policy = TrainedPolicy(trained, mode=mode)
    offline = predict_episodes(trained, eps)
    T = max(e.length for e in eps)
    state, start = None, np.ones(2, bool)
    t_env = [0, 0]
    for _ in range(T + 3):
        obs = {k: np.stack([e.observations[k][t_env[i]] for i, e in enumerate(eps)]) for k in eps[0].observations}
        action, state = policy.predict(obs, state, start)
        for i in range(len(eps)):
            p = offline[i]
            if mode == "blend":
                np.testing.assert_allclose(
                    action[i], np.clip(p["action"][t_env[i]], policy.low, policy.high), atol=1e-5
                )
                continue
            # argmax: the most likely primitive's action; where two are within rounding of the top (a model trained for one
            # epoch is nearly uniform), stepping may pick either
            lam = p["lam"][t_env[i]]
            refs = [
                np.clip(p["primitive_actions"][t_env[i], k], policy.low, policy.high)
                for k in np.flatnonzero(lam >= lam.max() - 1e-4)
            ]
            assert any(np.allclose(action[i], r, atol=1e-5) for r in refs), (action[i], refs)
        start = np.zeros(2, bool)
        for i, e in enumerate(eps):
            t_env[i] += 1
            if t_env[i] == e.length:
                t_env[i], start[i] = 0, True
    return policy, obs


@pytest.mark.parametrize("mode", ["blend", "argmax"])
def test_predict_step_by_step_matches_whole_sequence(trained, synthetic, mode):
    policy, obs = check_step_by_step_matches_whole_sequence(trained, synthetic.split("test")[:2], mode)
    single, _ = policy.predict({k: v[0] for k, v in obs.items()})
    assert single.shape == (2,)


def test_default_mode_is_blend_off_the_dial(trained):
    assert TrainedPolicy(trained).mode == "blend"


def test_bidirectional_model_is_not_a_policy(synthetic):
    tm, _ = fit_pico(tiny_cfg(epochs=1, bidirectional=True), synthetic)
    with pytest.raises(ValueError, match="bidirectional"):
        TrainedPolicy(tm)


# ---------------------------------------------------------------- real envs (need pico_gym's envs)

REAL_ENVS = {"pico_gym/HuskyUR5ReachGraspLift-v0": "paper", "pico_gym/JacoDial-v0": "control"}


@pytest.fixture(scope="module", params=sorted(REAL_ENVS))
def real_policy(request):
    from pico_gym import datasets

    env_id = request.param
    ds = datasets.collect(env_id, episodes=2, seed=0, progress=False)
    ds.splits = {"train": np.array([0, 1]), "test": np.array([1])}
    tm, _ = fit_pico(tiny_cfg(epochs=1, features=REAL_ENVS[env_id], window=100 if "Husky" in env_id else None), ds)
    return tm


@pytest.mark.parametrize("n_envs", [1, 2])
def test_policy_runs_under_evaluate_policy(real_policy, n_envs):
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv

    from trainers.core.closed_loop import make_env

    tm = real_policy
    # short episodes keep the test fast: TimeLimit via max_episode_steps
    venv = DummyVecEnv([lambda: make_env(tm.env_id, tm.env_kwargs, max_episode_steps=60) for _ in range(n_envs)])
    venv.seed(0)
    rewards, lengths = evaluate_policy(
        TrainedPolicy(tm), venv, n_eval_episodes=2, return_episode_rewards=True, warn=False
    )
    venv.close()
    assert len(rewards) == 2 and all(0 < n <= 60 for n in lengths) and np.all(np.isfinite(rewards))


def test_episode_outcome_names_how_an_episode_ended():
    from trainers.core.closed_loop import episode_outcome

    assert episode_outcome({"is_success": True, "TimeLimit.truncated": True}) == "success"
    assert episode_outcome({"is_success": False, "wrong_press": True}) == "wrong_press"
    assert episode_outcome({"is_success": False, "TimeLimit.truncated": True}) == "time_limit"
    assert episode_outcome({}) == "other"


def test_dart_covariance_is_the_learners_error_second_moment(trained, synthetic):
    from trainers.rounds.dart import estimate_covariance

    cov = estimate_covariance(trained, synthetic)
    assert cov.shape == (2, 2) and np.allclose(cov, cov.T) and np.linalg.eigvalsh(cov).min() >= -1e-12
    eps = synthetic.split("test")
    err = np.concatenate([e.actions - p["action"] for e, p in zip(eps, predict_episodes(trained, eps))])
    np.testing.assert_allclose(np.trace(cov), (err**2).sum(1).mean(), rtol=1e-5)
    iso = estimate_covariance(trained, synthetic, isotropic=True)
    np.testing.assert_allclose(iso, np.eye(2) * np.trace(cov) / 2)


@pytest.fixture(scope="module")
def dial_data():
    from pico_gym import datasets

    ds = datasets.collect("pico_gym/JacoDial-v0", episodes=3, seed=0, progress=False)
    ds.splits = {"train": np.array([0, 1]), "test": np.array([2])}
    return ds


def dial_pico(ds, path, primitive_inputs="state", **kw):
    """Frozen-library PICO on the dial's paper state: the default metacontroller there is the slot one."""
    from trainers.methods.library import PretrainConfig, pretrain_library

    lib, _ = pretrain_library(
        PretrainConfig(run_dir="", progress=False, epochs=1, primitive_hidden=(32,), primitive_inputs=primitive_inputs),
        ds,
    )
    lib.save(path)
    cfg = PicoConfig(
        library=str(path), epochs=1, batch_size=8, run_dir="", progress=False, hidden=8, encoder=(8,), **kw
    )
    return fit_pico(cfg, ds)[0]


@pytest.fixture(scope="module")
def dial_slot_model(dial_data, tmp_path_factory):
    return dial_pico(dial_data, tmp_path_factory.mktemp("dial_lib") / "library.pt"), dial_data


def test_dial_slot_inputs_and_motion_evidence_round_trip_and_act_as_a_policy(dial_data, tmp_path):
    """Primitive k reads the joint angles + key vector k; the metacontroller reads the motion residuals."""
    tm = dial_pico(dial_data, tmp_path / "library.pt", primitive_inputs="slot", motion_evidence=True)
    joints = list(range(9))
    assert tm.model.library.inputs == [joints + [9 + 3 * k, 10 + 3 * k, 11 + 3 * k] for k in range(10)]
    assert tm.model.evidence and tm.model.inverse_dynamics.abs().sum() > 0
    loaded = TrainedModel.load(tm.save(tmp_path / "ev.pt"))
    assert loaded.model.library.inputs == tm.model.library.inputs
    x = torch.randn(2, 6, 39)
    assert torch.equal(loaded.model(x).lam, tm.model(x).lam)
    # primitive k ignores the other digits' key vectors
    y = x.clone()
    y[..., 12:] = 0.0
    assert torch.equal(tm.model.primitive_actions(x)[..., 0, :], tm.model.primitive_actions(y)[..., 0, :])
    assert not torch.equal(tm.model.primitive_actions(x)[..., 1, :], tm.model.primitive_actions(y)[..., 1, :])
    check_step_by_step_matches_whole_sequence(loaded, [dial_data.episodes[2], dial_data.episodes[0]], "argmax")


def test_dial_slot_metacontroller_round_trips_and_acts_as_a_policy(dial_slot_model, tmp_path):
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv

    from trainers.core.closed_loop import make_env

    tm, ds = dial_slot_model
    assert tm.model.slots == (9, 39) and tm.features.slots == "key_vectors"
    assert (
        TrainedPolicy(tm).mode == "argmax" and TrainedPolicy(tm, mode="blend").mode == "blend"
    )  # the dial's default mode
    loaded = TrainedModel.load(tm.save(tmp_path / "slots.pt"))
    a, b = predict_episodes(tm, ds.episodes[2:]), predict_episodes(loaded, ds.episodes[2:])
    np.testing.assert_array_equal(a[0]["lam"], b[0]["lam"])
    for mode in ("blend", "argmax"):
        check_step_by_step_matches_whole_sequence(loaded, [ds.episodes[2], ds.episodes[0]], mode)
    venv = DummyVecEnv([lambda: make_env(tm.env_id, tm.env_kwargs, max_episode_steps=40) for _ in range(2)])
    venv.seed(0)
    rewards, lengths = evaluate_policy(
        TrainedPolicy(loaded), venv, n_eval_episodes=2, return_episode_rewards=True, warn=False
    )
    venv.close()
    assert len(rewards) == 2 and all(0 < n <= 40 for n in lengths)


def test_trace_episode_records_the_policys_primitive_and_the_shadowing_experts_label(tmp_path):
    """A disturbed dial episode, traced: per step the policy's most likely primitive and the expert's label; the disturbance's step."""
    from pico_gym import datasets
    from trainers.core.closed_loop import trace_episode
    from trainers.core.policy import TrainedPolicy
    from trainers.methods.library import PretrainConfig, pretrain_library
    from trainers.methods.pico import PicoConfig, fit_pico

    data = tmp_path / "dial.npz"
    ds = datasets.collect("pico_gym/JacoDial-v0", episodes=3, seed=0, progress=False)
    datasets.save(ds, data)
    _, lib = pretrain_library(
        PretrainConfig(data=str(data), epochs=1, run_dir=str(tmp_path), name="lib", progress=False), ds
    )
    trained, _ = fit_pico(
        PicoConfig(
            data=str(data), library=lib["library"], epochs=1, hidden=16, run_dir=str(tmp_path), name="p", progress=False
        ),
        ds,
    )
    t = trace_episode(TrainedPolicy(trained), seed=20_000, env_kwargs={"disturbance": "impulse"})
    assert len(t["policy"]) == len(t["expert"]) > 0 and t["primitive_names"] == list(ds.primitive_names)
    assert set(t["policy"]) <= set(range(10)) and set(t["expert"]) <= set(range(10))
    assert t["disturbed_at"] is None or 0 <= t["disturbed_at"] < len(t["policy"])
    assert t == trace_episode(
        TrainedPolicy(trained), seed=20_000, env_kwargs={"disturbance": "impulse"}
    )  # deterministic


def test_scheduled_episodes_start_like_one_seeded_env_and_park_after_their_share():
    """episode_starts + ScheduledEpisodes: episodes 0-4 of one env seeded once, split over two envs, start from the same
    states; after its share an env parks (its simulation no longer steps)."""
    from trainers.core.closed_loop import ScheduledEpisodes, episode_starts, make_env

    env_id = "pico_gym/JacoDial-v0"
    ref = make_env(env_id)
    firsts = [ref.reset(seed=7 if i == 0 else None)[0]["observation"] for i in range(5)]
    ref.close()
    starts = episode_starts(env_id, 5, seed=7)
    got = []
    for share in (starts[:2], starts[2:]):
        env = ScheduledEpisodes(make_env(env_id), share)
        for _ in share:
            got.append(env.reset(seed=123)[0]["observation"])  # the seed is ignored while starts are left
            env.step(env.action_space.sample())
        parked_obs, _ = env.reset()
        t = env.unwrapped.data.time
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert (
            env.unwrapped.data.time == t
            and reward == 0.0
            and not (terminated or truncated)
            and np.array_equal(obs["observation"], parked_obs["observation"])
        )
        env.close()
    assert all(np.array_equal(a, b) for a, b in zip(got, firsts))
    assert not np.array_equal(firsts[0], firsts[1])


class RecordingPolicy(TrainedPolicy):
    """Records the first observation of every episode it acts in (``episode_start``)."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.firsts: list[np.ndarray] = []

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.atleast_2d(observation["observation"])
        starts = np.ones(len(obs), bool) if episode_start is None else np.asarray(episode_start, bool)
        self.firsts += [o.copy() for o, s in zip(obs, starts) if s]
        return super().predict(observation, state, episode_start, deterministic)


@pytest.mark.parametrize("n_envs", [1, 2, 5])
def test_batched_closed_loop_evaluation_runs_the_episodes_of_one_seeded_env(real_policy, n_envs):
    """Whatever n_envs, evaluate_closed_loop runs the episodes a seeded one-env DummyVecEnv runs (how it ran unbatched):
    the same first observations, returns and lengths."""
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from trainers.core.closed_loop import evaluate_closed_loop, make_env

    tm = real_policy
    short = {"max_episode_steps": 50}
    venv = DummyVecEnv([lambda: Monitor(make_env(tm.env_id, {**(tm.env_kwargs or {}), **short}))])
    venv.seed(3)
    ref = RecordingPolicy(tm)
    rewards, lengths = evaluate_policy(ref, venv, n_eval_episodes=5, return_episode_rewards=True, warn=False)
    venv.close()
    batched = RecordingPolicy(tm)
    r = evaluate_closed_loop(batched, episodes=5, n_envs=n_envs, seed=3, env_kwargs=short)
    assert r["episodes"] == 5 and r["mean_length"] == np.mean(lengths)
    assert r["mean_return"] == pytest.approx(float(np.mean(rewards)), abs=1e-9)
    # the reference's 5 episodes all ran (in another order); the only other first observations are those of the envs parked
    # after their share (the reset after their last episode: evaluate_policy keeps their episode_start set), one per env at most
    got = {tuple(o) for o in batched.firsts}
    assert len(ref.firsts) == 5 and {tuple(o) for o in ref.firsts} <= got and len(got) <= 5 + n_envs - 1


def test_rollouts_default_number_of_envs_is_the_one_the_cli_shows():
    from trainers.cli import build_parser
    from trainers.commands import RolloutOptions
    from trainers.core.closed_loop import DEFAULT_N_ENVS
    from trainers.core.options import parse_options

    args = build_parser(["rollout", "x"]).parse_args(["rollout", "x"])
    assert parse_options(RolloutOptions, args).n_envs == DEFAULT_N_ENVS


def test_the_policy_adapter_keeps_its_old_name():
    """``PicoPolicy`` (the name from when PICO was the only model it wrapped) is the same class as ``TrainedPolicy``."""
    from trainers.core.policy import PicoPolicy, TrainedPolicy

    assert PicoPolicy is TrainedPolicy and TrainedPolicy.__name__ == "TrainedPolicy"
