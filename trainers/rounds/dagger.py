"""DAgger (Ross et al., 2011): the learner acts, the scripted expert labels the states it visits.

Behavior cloning from expert demos alone leaves the learner in states the expert
never visits. On the Husky task the typical one is a missed primitive switch:
a metacontroller that learned to recognise ``grasp`` partly from the gripper
starting to close (the trace of the expert's own grasp command, one step after
the switch: offline the label lags the truth by 1-2 steps, which costs nothing)
descends past the grasp pose with the gripper open and waits there forever.
DAgger puts exactly those states into the data, labeled by the expert:

* [`run_dagger_episode`][trainers.rounds.dagger.run_dagger_episode] runs one episode with the trained policy acting
  (or the expert, per step, with probability ``beta``) and the scripted expert
  *shadowing* it: the expert sees every observation, so its phase logic follows
  the learner's trajectory, and its clean action and primitive are recorded as
  the targets. If the learner's action stays far from the expert's (max
  absolute difference over the action dimensions above ``takeover_threshold``)
  for ``takeover_steps`` steps in a row, the expert takes over for the rest of
  the episode, so a stuck learner adds one short stuck stretch and then the
  expert's recovery, not thousands of identical steps.
* [`aggregate`][trainers.rounds.dagger.aggregate] appends such episodes to a dataset as training-only data:
  ``metadata["aggregation"]`` records how many leading episodes are the
  original demos, and [`trainers.core.data.make_splits`][trainers.core.data.make_splits] splits only those
  (the test split stays expert demos, so offline metrics stay comparable) and
  appends the rest to ``train``.

``pico-train dagger CHECKPOINT --episodes 50 --out data/husky_dagger1.npz``
collects and aggregates one round; retrain on the new file with the same split seed.
``pico-train dagger-rounds CHECKPOINT --out runs/dagger`` ([`dagger_rounds`][trainers.rounds.dagger.dagger_rounds]) runs
rounds of collect, aggregate, retrain and evaluate until the closed-loop success stops rising,
and reports them round by round.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from pico_gym.datasets import DemoDataset, Episode, episode_seed, load_any, save
from pico_gym.datasets.collect import EpisodeRecorder
from pico_gym.datasets.format import OBS_KEYS
from pico_gym.files import atomic_write_json
from pico_gym.progress import progress_bar
from trainers.core.checkpoint import TrainedModel
from trainers.core.closed_loop import evaluate_closed_loop, make_env
from trainers.core.model import acts
from trainers.core.options import check_config, config_from_dict, option
from trainers.core.policy import TrainedPolicy, not_a_policy
from trainers.core.registry import get_method
from trainers.methods.library import PretrainConfig, load_library, pretrain_library

__all__ = [
    "DaggerRounds",
    "aggregate",
    "base_episode_count",
    "Takeover",
    "collect_dagger",
    "dagger_rounds",
    "format_rounds",
    "run_dagger_episode",
]


@dataclasses.dataclass(frozen=True)
class Takeover:
    """How the expert steps in during a DAgger episode (the rules of every caller: CLI, rounds, one episode)."""

    beta: float = option(0.0, minimum=0.0, maximum=1.0)
    """per-step probability that the expert's action is executed instead of the learner's"""
    takeover_steps: int = option(25, minimum=1)
    """the expert takes over after this many steps in a row far from its action (the takeover window)"""
    takeover_threshold: float = option(0.5, minimum=0.0)
    """'far': max |learner - expert| over the action dims above this (normalized units)"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {
        "expert takeover": ("beta", "takeover_steps", "takeover_threshold")
    }

    def __post_init__(self):
        check_config(self)


def run_dagger_episode(
    policy: TrainedPolicy,
    env,
    expert,
    ep_seed: int,
    beta: float = 0.0,
    takeover_steps: int = 25,
    takeover_threshold: float = 0.5,
    stop_on_success: bool = True,
) -> tuple[Episode, dict[str, Any]]:
    """One on-policy episode labeled by ``expert``; returns it and ``{"takeover_step": int | None}``.

    ``Episode.actions`` and ``primitives`` are the expert's clean actions and
    labels at the visited states; ``executed_actions`` what was sent to the env;
    ``noise_level`` is NaN (no DART noise: the deviation is the learner's own).
    """
    Takeover(beta, takeover_steps, takeover_threshold)  # its ranges, before the episode
    rng = np.random.default_rng([int(ep_seed), 0xDA66])
    obs, _ = env.reset(seed=int(ep_seed))
    state, start = None, np.ones(1, dtype=bool)
    rec = EpisodeRecorder()
    far, takeover, t = 0, None, 0
    done = False
    while not done:
        clean, primitive = expert.act(obs)
        executed = clean
        if takeover is None:
            learner, state = policy.predict({k: np.asarray(v)[None] for k, v in obs.items()}, state, start)
            start = np.zeros(1, dtype=bool)
            far = far + 1 if np.abs(learner[0] - clean).max() > takeover_threshold else 0
            if far >= takeover_steps:
                takeover = t
            elif rng.random() >= beta:
                executed = learner[0]
        obs, done = rec.step(env, obs, clean, executed, primitive, stop_on_success)
        t += 1
    ep = rec.episode(obs, seed=ep_seed, noise_level=float("nan"))
    return ep, {"takeover_step": takeover}


def collect_dagger(
    trained: TrainedModel,
    episodes: int,
    seed: int = 1,
    mode: str | None = None,
    beta: float = 0.0,
    takeover_steps: int = 25,
    takeover_threshold: float = 0.5,
    progress: bool = True,
) -> tuple[list[Episode], dict[str, Any]]:
    """``episodes`` on-policy episodes of ``trained``'s env (reset seeds ``episode_seed(seed, i)``).

    Returns the episodes and a summary: learner successes (episodes that
    succeeded with no takeover), takeovers, steps.
    """
    import pico_gym

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    policy = TrainedPolicy(trained, mode=mode)
    env = make_env(trained.env_id, trained.env_kwargs, stop_on_success=False)
    expert = pico_gym.make_expert(env)
    out: list[Episode] = []
    learner_successes = takeovers = 0
    bar = None
    if progress:
        bar = progress_bar(total=episodes, desc="dagger", unit="ep")
    try:
        for i in range(episodes):
            ep, info = run_dagger_episode(
                policy, env, expert, episode_seed(seed, i), beta, takeover_steps, takeover_threshold
            )
            out.append(ep)
            took = info["takeover_step"] is not None
            takeovers += took
            learner_successes += ep.success and not took
            if bar is not None:
                bar.set_postfix(
                    learner_success=f"{learner_successes / (i + 1):.0%}", takeovers=takeovers, refresh=False
                )
                bar.update(1)
    finally:
        env.close()
        if bar is not None:
            bar.close()
    summary = {
        "episodes": episodes,
        "seed": int(seed),
        "mode": policy.mode,
        "beta": float(beta),
        "takeover_steps": int(takeover_steps),
        "takeover_threshold": float(takeover_threshold),
        "learner_successes": int(learner_successes),
        "takeovers": int(takeovers),
        "steps": int(sum(e.length for e in out)),
    }
    return out, summary


def base_episode_count(dataset: DemoDataset) -> int:
    """How many leading episodes are the original demos (all of them if nothing was aggregated)."""
    return int(dataset.metadata.get("aggregation", {}).get("base_episodes", len(dataset)))


def aggregate(dataset: DemoDataset, episodes: list[Episode], info: dict[str, Any], weight: int = 1) -> DemoDataset:
    """A new dataset: ``dataset`` plus ``episodes`` as training-only data (``info`` goes into the metadata).

    ``weight``: how many times each new episode counts in the training split (it is listed that many
    times, so every epoch's batches and the library's steps hold it that often); the demos count once.
    """
    if not episodes:
        raise ValueError("nothing to aggregate: no episodes")
    if isinstance(weight, bool) or not isinstance(weight, (int, np.integer)) or weight < 1:
        raise ValueError(f"the aggregation weight must be an integer >= 1, got {weight!r}")
    ref = dataset.episodes[0]
    for ep in episodes:
        for k in OBS_KEYS:
            if ep.observations[k].shape[1:] != ref.observations[k].shape[1:]:
                raise ValueError(
                    f"episode {k} has shape {ep.observations[k].shape[1:]}, the dataset's {ref.observations[k].shape[1:]}"
                )
        if ep.actions.shape[1:] != ref.actions.shape[1:]:
            raise ValueError(
                f"episode actions have shape {ep.actions.shape[1:]}, the dataset's {ref.actions.shape[1:]}"
            )
    meta = copy.deepcopy(dataset.metadata)
    agg = meta.setdefault("aggregation", {"base_episodes": len(dataset), "rounds": []})
    agg["rounds"].append(dict(info, first_episode=len(dataset), episodes=len(episodes), weight=int(weight)))
    all_eps = list(dataset.episodes) + list(episodes)
    splits = {k: np.asarray(v, dtype=np.int64) for k, v in dataset.splits.items()}
    new_train = np.tile(np.arange(len(dataset), len(all_eps), dtype=np.int64), int(weight))
    splits["train"] = np.concatenate([splits.get("train", np.zeros(0, np.int64)), new_train])
    return DemoDataset(episodes=all_eps, metadata=meta, splits=splits)


# ---------------------------------------------------------------- rounds until success stops rising

#: env-reset seeds of round r's DAgger episodes: episode_seed(COLLECT_SEED_BASE + 1000 r + seed, i) (32-bit hashes: never an
#: evaluation seed, which are ENV_SEED_BASE + seed + i)
COLLECT_SEED_BASE = 100
#: evaluation episodes of seed s reset with seeds from ENV_SEED_BASE + s (as the closed-loop table's)
ENV_SEED_BASE = 10_000


@dataclasses.dataclass(frozen=True)
class DaggerRounds(Takeover):
    """``pico-train dagger-rounds``: collect, aggregate, retrain, evaluate, until closed-loop success stops rising."""

    max_rounds: int = option(4, minimum=1)
    """most DAgger rounds"""
    episodes: int = option(100, minimum=1)
    """on-policy episodes collected per round (labeled by the shadowing expert)"""
    eval_episodes: int = option(100, minimum=1)
    """closed-loop episodes per evaluation (the same env seeds every round: ENV_SEED_BASE + seed)"""
    weight: int = option(1, minimum=1)
    """how many times each DAgger episode counts in the training split (the demos count once)"""
    patience: int = option(1, minimum=1)
    """stop after this many rounds in a row without a new best success rate"""
    mode: str | None = None
    """policy mode (default: the model's for the env)"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {
        "rounds": ("max_rounds", "episodes", "eval_episodes", "weight", "patience", "mode")
    }


def _retrain(
    trained: TrainedModel, dataset: DemoDataset, data_path: Path, folder: Path
) -> tuple[TrainedModel, dict[str, Any]]:
    """Train the checkpoint's method again, with its own settings, on ``dataset`` (saved at ``data_path``); a PICO model
    with a pretrained library gets its library pretrained again on the same data first (with the library's settings)."""
    spec = get_method(trained.method)  # the method that trained it, with its own settings
    where = {"data": str(data_path), "run_dir": str(folder), "resume": False, "progress": False}
    cfg = config_from_dict(spec.config_class, {**trained.config, **where, "name": "fit"})
    if getattr(cfg, "library", None):
        lib = load_library(cfg.library)
        lib_cfg = config_from_dict(PretrainConfig, {**lib.config, **where, "name": "library"})
        _, s = pretrain_library(lib_cfg, dataset)
        cfg = dataclasses.replace(cfg, library=s["library"])
    return spec.fit_function(cfg, dataset)


def _evaluate(trained: TrainedModel, settings: DaggerRounds, seed: int) -> dict[str, Any]:
    r = evaluate_closed_loop(
        TrainedPolicy(trained, mode=settings.mode), episodes=settings.eval_episodes, seed=ENV_SEED_BASE + seed
    )
    return {k: r[k] for k in ("success_rate", "outcomes", "mean_length")}


def dagger_rounds(
    checkpoint: str | Path, out: str | Path, settings: DaggerRounds, progress: Any = print
) -> dict[str, Any]:
    """DAgger rounds from ``checkpoint`` (a ``fit`` run of pico, bc or taco) into ``out``; returns the summary in ``out/rounds.json``.

    Round ``r`` collects ``settings.episodes`` on-policy episodes with the current policy (the shadowing expert labels
    them), aggregates them into the previous round's data (``out/round<r>/data.npz``), retrains the method with the
    checkpoint's own settings and split seed (and, for PICO, its library: ``out/round<r>/library``), and evaluates
    ``settings.eval_episodes`` closed-loop episodes on the same env seeds as round 0. It stops after ``patience``
    rounds without a new best success rate, or after ``max_rounds``. ``rounds`` lists every round (success, outcomes,
    expert labels used, offline test metrics); ``best`` is the round with the highest success (the earliest on ties).
    """
    out = Path(out)
    trained = TrainedModel.load(checkpoint)
    if not acts(trained.model):
        raise ValueError(f"{checkpoint}: DAgger rounds retrain a policy; {not_a_policy(trained)}")
    data_path = trained.config.get("data")
    if not data_path:
        raise ValueError(f"{checkpoint} does not record its dataset file")
    dataset = load_any(data_path, trained.config.get("minari_root"))
    if trained.dataset_sha256 and dataset.sha256 != trained.dataset_sha256:
        raise ValueError(
            f"{data_path} changed since {checkpoint} was trained on it (sha256 {trained.dataset_sha256} then, {dataset.sha256} now)"
        )
    if out.exists() and any(out.iterdir()):
        raise OSError(f"--out {str(out)!r} exists and is not empty; pick another folder")
    out.mkdir(parents=True, exist_ok=True)
    seed = int(trained.config.get("seed", 0))
    first = _evaluate(trained, settings, seed)
    rounds = [
        {"round": 0, "run": str(checkpoint), "data": str(data_path), **first, "expert_labels": 0, "dagger_episodes": 0}
    ]
    progress(f"dagger-rounds: round 0 ({checkpoint}): success {first['success_rate']:.1%} of {settings.eval_episodes}")
    best, stale, labels, current = 0, 0, 0, trained
    for r in range(1, settings.max_rounds + 1):
        folder = out / f"round{r}"
        episodes, info = collect_dagger(
            current,
            settings.episodes,
            seed=COLLECT_SEED_BASE + 1000 * r + seed,
            mode=settings.mode,
            beta=settings.beta,
            takeover_steps=settings.takeover_steps,
            takeover_threshold=settings.takeover_threshold,
            progress=False,
        )
        labels += info["steps"]
        dataset = aggregate(
            dataset, episodes, dict(info, checkpoint=str(rounds[-1]["run"]), round=r), weight=settings.weight
        )
        path = folder / "data.npz"
        folder.mkdir(parents=True, exist_ok=True)
        save(dataset, path)
        current, summary = _retrain(current, dataset, path, folder)
        row = {
            "round": r,
            "run": summary["run"],
            "data": str(path),
            **_evaluate(current, settings, seed),
            "expert_labels": labels,
            "dagger_episodes": r * settings.episodes,
            "learner_alone": info["learner_successes"],
            "takeovers": info["takeovers"],
            "test": {
                k: summary["test"].get(k)
                for k in ("label_accuracy", "action_mse", "action_mse_normalized")
                if k in summary["test"]
            },
        }
        rounds.append(row)
        improved = row["success_rate"] > rounds[best]["success_rate"]
        best, stale = (r, 0) if improved else (best, stale + 1)
        progress(
            f"dagger-rounds: round {r}: success {row['success_rate']:.1%} (learner alone in {info['learner_successes']} of "
            f"{settings.episodes} DAgger episodes, {info['takeovers']} takeovers, {labels} expert labels so far)"
        )
        atomic_write_json(
            out / "rounds.json", {"settings": dataclasses.asdict(settings), "rounds": rounds, "best": best}
        )
        if stale >= settings.patience:
            break
    result = {"settings": dataclasses.asdict(settings), "rounds": rounds, "best": best, "seed": seed}
    atomic_write_json(out / "rounds.json", result)
    return result


def format_rounds(r: dict[str, Any]) -> str:
    """The round-by-round table ``pico-train dagger-rounds`` prints."""
    lines = ["round  success  wrong press  time limit  DAgger episodes  expert labels  test label acc  run"]
    for x in r["rounds"]:
        o = x["outcomes"]
        acc = x.get("test", {}).get("label_accuracy")
        lines.append(
            f"{x['round']:<6d} {x['success_rate']:<8.1%} {o.get('wrong_press', 0):<12d} {o.get('time_limit', 0):<11d} "
            f"{x['dagger_episodes']:<16d} {x['expert_labels']:<14d} {'-' if acc is None else f'{acc:.4f}':<15s} {x['run']}"
        )
    b = r["rounds"][r["best"]]
    lines.append(
        f"best: round {r['best']} ({b['success_rate']:.1%}), {b['expert_labels']} expert labels beyond the demos: {b['run']}"
    )
    return "\n".join(lines)
