"""How many primitives does a dataset need beyond a library? (``pico-train discover``, ``pico-train library add``)

The paper's gap discovery is told how many primitives are missing. Here the count is
found by **growing one gap primitive at a time**:

1. fit PICO with the library and ``n`` gap primitives (``n = 0`` with a library, ``1``
   without one), on the train split only;
2. score it on the validation demos (carved out of the train split, never trained
   on; the test split is not looked at): the reconstruction MSE in normalized action
   units (of the blended action with ``--loss blend``; with ``mixture`` / ``nll``, which
   score each primitive on its own action, of each step's most likely primitive) and
   each gap primitive's *share*, the fraction of validation steps whose most likely
   primitive it is;
3. accept ``n + 1`` over ``n`` when it lowers the validation MSE by at least
   ``margin`` (relative: ``mse[n + 1] <= (1 - margin) mse[n]``) **and** every gap
   primitive of the ``n + 1`` model wins at least ``min_share`` of the steps;
   stop at the first ``n + 1`` that is not accepted (or at ``max_new``).

Why this rule: a missing behaviour costs the library a large error on its steps, and
one primitive that learns it removes most of that error (Husky: the validation MSE
falls several-fold), whereas a primitive that duplicates one the library has only
fits noise and boundary steps: a small gain, and it wins few steps. Growing is also
the natural operation for a library that keeps receiving new data, and every
candidate is a complete PICO fit whose figures are reported (``discovery.json``),
so the choice can be checked. The cost is one PICO fit per candidate count
(``chosen + 2`` fits with a library).

With ``--search em --split`` each count also tries *splitting* every gap primitive in two (`_EmSearch.split`): one
grown primitive that averages several missing behaviours is not taken apart by growing another, which starts from a
few worst-explained steps. A split is kept when it is *decisive*: on the validation stretches (runs of steps) of the
primitive it split, the half that explains a stretch does so ``split_ratio`` times better than the other
(error-weighted geometric mean), where two halves of one behaviour explain each stretch about as well. Else the grown
candidate is scored as above.

The chosen model's gap primitives become library primitives
(`trainers.methods.library.grow_library`): ``pico-train library add`` writes
them as the library's next version; when the count is 0, nothing is written.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import torch

import pico_gym
from pico_gym import datasets
from pico_gym.files import OutputLock, atomic_write_json
from trainers.core.checkpoint import TrainedModel
from trainers.core.data import (
    Normalizer,
    default_feature_set,
    fit_state_normalizer,
    make_splits,
    require_labels,
    resolve_features,
    sequence_data,
)
from trainers.core.evaluation import predict_episodes
from trainers.core.loop import filter_by_noise, seed_everything, split_train_val
from trainers.core.nets import StackedMLP, mlp
from trainers.core.options import ConfigError, check_config, config_from_dict, config_to_dict, option
from trainers.core.registry import MethodSpec, get_method
from trainers.methods.library import (
    fresh_names,
    grow_library,
    library_record,
    load_library,
    remove_primitives,
    train_primitives,
)
from trainers.methods.pico import PicoConfig, build_pico, fit_pico

__all__ = ["DiscoverConfig", "base_method", "discover", "format_discovery", "library_lines", "split_gain"]


@dataclasses.dataclass(frozen=True)
class _DiscoverMethod(MethodSpec):
    """PICO's method spec whose per-env defaults also hold the search's: an env's task spec ``training["discover"]``
    over ``training["pico"]`` (the dial's: ``--search em --split``)."""

    def defaults_for(self, env_id: str) -> dict[str, Any]:
        return {**super().defaults_for(env_id), **pico_gym.task_spec(env_id).training_defaults("discover")}


def base_method() -> MethodSpec:
    """The method every candidate fit of the search is (PICO): its per-env defaults (and the env's ``discover`` ones) are the search's."""
    pico = get_method("pico")
    return _DiscoverMethod(**{f.name: getattr(pico, f.name) for f in dataclasses.fields(pico)})


#: PICO settings that discovery's candidate fits change from PICO's own defaults
_PICO_DEFAULTS = {"exp_name": "discover"}


@dataclasses.dataclass
class DiscoverConfig:
    """Gap discovery without a given count: PICO fits with 0, 1, 2, ... gap primitives until one more stops paying off.

    ``pico`` holds the settings of every candidate fit (data, library, ``missing``, training); the other fields are
    the search's. On the command line and in JSON both are one flat namespace (``flat_parts``): ``--epochs`` is
    ``pico.epochs``, ``--max-new`` the search's own.
    """

    flat_parts: ClassVar[dict[str, type]] = {"pico": PicoConfig}
    part_defaults: ClassVar[dict[str, dict[str, Any]]] = {"pico": _PICO_DEFAULTS}
    #: ``--help`` groups: the search first, then PICO's settings for every candidate fit
    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {
        "search": ("library", "missing", "max_new", "margin", "min_share", "search", "score", "names"),
        "hard EM (--search em)": ("split", "split_ratio", "em_rounds", "em_epochs", "em_seed_share", "em_window"),
    }

    pico: PicoConfig = dataclasses.field(default_factory=lambda: PicoConfig(**_PICO_DEFAULTS))
    """the candidate fits' PICO settings (data, library, missing, training)"""
    max_new: int = option(4, minimum=0)
    """most gap primitives to try"""
    margin: float = option(0.3, minimum=0.0, below=1.0)
    """accept one more gap primitive only if it lowers the validation reconstruction MSE by at least this fraction"""
    min_share: float = option(0.02, minimum=0.0, below=1.0)
    """... and only if every gap primitive then wins at least this fraction of the validation steps"""
    search: Literal["pico", "em"] = "pico"
    """how each candidate count is fitted: pico (a full PICO fit each) or em (hard EM of the gap primitives alone)"""
    score: Literal["chosen", "best"] | None = None
    """MSE --margin compares: chosen or best (each step's closest primitive); default chosen (best with --search em)"""
    split: bool = False
    """--search em: each count also tries splitting each gap primitive in two; a decisive split beats a new one"""
    split_ratio: float = option(2.0, minimum=1.0)
    """--split: keep a split if the half that explains a stretch does so this many times better (geometric mean)"""
    em_rounds: int = option(4, minimum=0)
    """--search em: reassign-and-refit rounds after each new gap primitive's first fit"""
    em_epochs: int = option(5, minimum=1)
    """--search em: max BC epochs of each gap-primitive fit (early-stopped on the validation steps closest to it)"""
    em_seed_share: float = option(0.05, above=0.0, below=1.0)
    """--search em: share of the worst-explained training steps that a new gap primitive is first fit to"""
    em_window: int = option(1, minimum=1)
    """--search em: in-demo window (steps) averaging each primitive's error before a step is assigned (1: off)"""
    names: tuple[str, ...] = ()
    """names of the gap primitives it keeps, in order (default new_0, new_1, ...; unused names are ignored)"""

    @classmethod
    def of(cls, **flat: Any) -> DiscoverConfig:
        """The config from flat keyword arguments, as the command line gives them: ``DiscoverConfig.of(data=..., epochs=2, max_new=1)``."""
        return config_from_dict(cls, flat)

    def __post_init__(self):
        check_config(self)
        if not isinstance(self.pico, PicoConfig):
            raise ConfigError(
                f"DiscoverConfig.pico must be a PicoConfig, got {type(self.pico).__name__} (flat settings: DiscoverConfig.of(...))"
            )
        if self.pico.gap_primitives is not None:
            raise ConfigError(
                "--gap-primitives must be unset: discover finds the number of gap primitives itself (use `fit` to give it), "
                f"got {self.pico.gap_primitives}"
            )
        if self.score is None:
            self.score = "best" if self.search == "em" else "chosen"
        if self.search == "em" and self.score != "best":
            raise ConfigError(
                "--search em fits no metacontroller per candidate, so it can only score each step's closest primitive: use --score best"
            )
        if self.split and self.search != "em":
            raise ConfigError(
                "--split splits the gap primitives that hard EM grew: use it with --search em (a --search pico candidate is a whole PICO fit)"
            )
        if self.pico.library is None and self.max_new < 1:
            raise ConfigError(
                f"--max-new must be >= 1 without a --library (there is nothing to start from), got {self.max_new}"
            )
        if not self.pico.run_dir:
            raise ConfigError(
                f"--run-dir must be given: discover writes its candidates' runs there, got {self.pico.run_dir!r}"
            )


def _scores(trained: TrainedModel, episodes, loss: str, score: str = "chosen") -> dict[str, Any]:
    """Validation figures of one candidate: reconstruction MSE (normalized units) and each primitive's step share.

    ``score="chosen"``: the MSE of the action PICO's loss fits: the blended action for ``loss="blend"``; for
    ``mixture`` / ``nll`` (each primitive scored on its own action) the action of each step's most likely primitive.
    ``score="best"``: each step's error is that of the primitive closest to the demonstrated action (whatever the
    metacontroller chose): how well the library covers the data, without the metacontroller's labeling errors.
    """
    preds = predict_episodes(trained, episodes, 32)
    norm = trained.action_norm

    def step_errors(p, e):
        target = norm.normalize(e.actions)
        if score == "best":
            return ((norm.normalize(p["primitive_actions"]) - target[:, None]) ** 2).mean(-1).min(-1)
        if loss == "blend":
            return ((norm.normalize(p["action"]) - target) ** 2).mean(-1)
        chosen = p["primitive_actions"][np.arange(len(p["lam"])), p["lam"].argmax(-1)]
        return ((norm.normalize(chosen) - target) ** 2).mean(-1)

    err = np.concatenate([step_errors(p, e) for p, e in zip(preds, episodes)])
    won = np.concatenate([p["lam"].argmax(-1) for p in preds])
    shares = np.bincount(won, minlength=len(trained.primitive_names)) / max(len(won), 1)
    return {"val_mse": float(err.mean()), "shares": {n: float(s) for n, s in zip(trained.primitive_names, shares)}}


def discover(cfg: DiscoverConfig, dataset: datasets.DemoDataset | None = None, progress: Any = print) -> dict[str, Any]:
    """Run the growing search (module docstring); returns the summary written to ``<run>/discovery.json``.

    Keys: ``chosen`` (the count), ``reason``, ``candidates`` (per count: ``val_mse``, ``shares``, ``gain``,
    ``accepted``, ``run``), ``test`` (the chosen model's test metrics), ``told`` (per candidate count:
    its test metrics, to compare with a run that was told the count), ``library`` (the grown library's file, or None
    when nothing was found), ``model`` (the chosen candidate's run folder). ``progress`` gets one line per candidate.
    """
    dataset = dataset if dataset is not None else datasets.load_any(cfg.pico.data, cfg.pico.minari_root)
    base = load_library(cfg.pico.library) if cfg.pico.library is not None else None
    if (
        base is not None and cfg.pico.missing
    ):  # the library the search grows: without the --missing primitives (as every fit uses it)
        base = remove_primitives(base, cfg.pico.missing, cfg.pico.library)
    splits = make_splits(dataset, cfg.pico.split_seed)
    train_idx, val_idx = split_train_val(
        filter_by_noise(dataset, splits["train"], cfg.pico.max_train_noise), cfg.pico.val_fraction, cfg.pico.seed
    )
    if len(val_idx) == 0:
        raise ValueError(
            f"discover scores candidates on validation demos, but the {len(train_idx)} training demo(s) leave none: "
            "use more demos or a larger --val-fraction"
        )
    train_steps = sum(dataset.episodes[i].length for i in train_idx)
    if cfg.max_new >= train_steps:
        raise ValueError(
            f"--max-new {cfg.max_new} asks for more primitives than the {train_steps} training steps of {cfg.pico.data} could hold"
        )
    name = cfg.pico.name or default_run_name(cfg, dataset.sha256)
    out = Path(cfg.pico.run_dir) / name
    with OutputLock(out, advice="wait for it to finish, or pick another --name"):  # one search per folder at a time
        return _discover_in(cfg, dataset, base, splits, train_idx, val_idx, name, out, progress)


#: settings that do not change what a search finds (left out of its default run name)
_NAME_FREE = ("progress", "threads", "run_dir", "name", "resume", "data", "minari_root", "tensorboard")


def default_run_name(cfg: DiscoverConfig, dataset_sha256: str | None) -> str:
    """``<data stem>__<exp>__s<seed>__<hash>``: the hash (8 hex digits) covers every setting that changes the search and the
    dataset's content, so two searches with other settings never share a folder (and the same search finds its own)."""
    settings = {k: v for k, v in config_to_dict(cfg).items() if k not in _NAME_FREE}
    digest = hashlib.sha1(
        json.dumps({"settings": settings, "data": dataset_sha256}, sort_keys=True, default=str).encode()
    ).hexdigest()[:8]
    return f"{Path(str(cfg.pico.data)).stem}__{cfg.pico.exp_name}__s{cfg.pico.seed}__{digest}"


def _candidate(cfg: DiscoverConfig, n: int, em: _EmSearch | None, dataset, val_eps, name: str, previous: dict | None):
    """Fit (or grow, with ``--search em``) the candidate with ``n`` gap primitives and score it against ``previous``:
    ``(row, trained or None, summary, gap state or None)``."""
    state, how, split = None, None, None
    if em is not None:
        score, state, how, split = em.best(n)
        gaps = em.gap_names(n)
        trained, summary = None, {"test": {}}
    else:
        trained, summary = fit_pico(dataclasses.replace(cfg.pico, gap_primitives=n, name=f"{name}/new{n}"), dataset)
        score = _scores(trained, val_eps, cfg.pico.loss, cfg.score)
        gaps = trained.model.gap_names
    row = {
        "new": n,
        **({"how": how} if how else {}),
        **score,
        "run": summary.get("run"),
        "epochs_run": summary.get("epochs_run"),
        "gap_min_share": min((score["shares"][g] for g in gaps), default=None),
        "test": _test_figures(summary),
    }
    if previous is not None:
        row["gain"] = 1.0 - row["val_mse"] / previous["val_mse"] if previous["val_mse"] > 0 else 0.0
        if (
            em is not None and em.splits
        ):  # every split tried (kept or not): its ratio and own gain (see _EmSearch.split)
            row["splits"] = dict(em.splits)
        row["accepted"] = (row["gain"] >= cfg.margin if split is None else split["ratio"] >= cfg.split_ratio) and row[
            "gap_min_share"
        ] >= cfg.min_share
    else:
        row["gain"], row["accepted"] = None, True
    return row, trained, summary, state


def _search(cfg: DiscoverConfig, dataset, base, train_idx, val_idx, name: str, progress: Any):
    """Grow one gap primitive at a time until one more stops paying off: ``(chosen count, reason, candidates, the chosen
    fit's (trained, summary))``."""
    val_eps = [dataset.episodes[i] for i in val_idx]
    candidates, models, chosen, reason = [], {}, None, ""
    start = 0 if base is not None and base.model.num > 0 else 1
    em = _EmSearch(cfg, cfg.pico, dataset, train_idx, val_idx) if cfg.search == "em" else None
    gap_states: dict[int, dict | None] = {}
    for n in range(start, cfg.max_new + 1):
        row, trained, summary, gap_states[n] = _candidate(
            cfg, n, em, dataset, val_eps, name, candidates[-1] if candidates else None
        )
        candidates.append(row)
        if trained is not None:
            models[n] = (trained, summary)
        gain = (
            ""
            if row["gain"] is None
            else f", MSE change {-row['gain']:+.1%} -> {'accepted' if row['accepted'] else 'rejected'}"
        )
        progress(
            f"discover: {n} gap primitive(s){' (' + row['how'] + ')' if row.get('how') else ''}: validation MSE {row['val_mse']:.5g}"
            + ("" if row["gap_min_share"] is None else f", smallest gap share {row['gap_min_share']:.1%}")
            + gain
            + "".join(
                f"; split {g}: ratio {x['ratio']:.2f}, own gain {x['own_gain']:.1%}"
                for g, x in row.get("splits", {}).items()
            )
        )
        if not row["accepted"]:
            chosen = n - 1
            why = (
                f"the validation MSE changed by {-row['gain']:+.1%} (accepting needs a fall of {cfg.margin:.0%} or more)"
                if row["gain"] < cfg.margin
                else f"a gap primitive won only {row['gap_min_share']:.1%} of the steps (< min share {cfg.min_share:.0%})"
            )
            reason = f"{chosen} gap primitive(s): with {n}, {why}"
            break
    if chosen is None:
        chosen = candidates[-1]["new"]
        reason = f"{chosen} gap primitive(s): every count up to --max-new {cfg.max_new} paid off (raise --max-new to look further)"
    if em is not None:  # the one PICO fit: the chosen count, from the gap primitives the search found
        del em
        trained, summary = fit_pico(
            dataclasses.replace(cfg.pico, gap_primitives=chosen, name=f"{name}/new{chosen}"),
            dataset,
            gap_states[chosen],
        )
        next(c for c in candidates if c["new"] == chosen).update(
            run=summary.get("run"), epochs_run=summary.get("epochs_run"), test=_test_figures(summary)
        )
        models[chosen] = (trained, summary)
    return chosen, reason, candidates, models[chosen]


def _discover_in(
    cfg: DiscoverConfig, dataset, base, splits, train_idx, val_idx, name: str, out: Path, progress: Any
) -> dict[str, Any]:
    """[`discover`][trainers.rounds.discovery.discover] in its locked run folder ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    chosen, reason, candidates, (trained, summary) = _search(cfg, dataset, base, train_idx, val_idx, name, progress)
    settings = {
        "max_new": cfg.max_new,
        "margin": cfg.margin,
        "min_share": cfg.min_share,
        "score": cfg.score,
        "search": cfg.search,
    }
    if cfg.search == "em":
        settings.update(
            split=cfg.split,
            split_ratio=cfg.split_ratio,
            em_rounds=cfg.em_rounds,
            em_epochs=cfg.em_epochs,
            em_seed_share=cfg.em_seed_share,
            em_window=cfg.em_window,
        )
    result: dict[str, Any] = {
        "chosen": chosen,
        "reason": reason,
        "candidates": candidates,
        "settings": settings,
        "data": str(cfg.pico.data),
        "dataset_sha256": dataset.sha256,
        "library_in": None if cfg.pico.library is None else str(cfg.pico.library),
        "model": summary.get("run"),
        "test": summary["test"] if len(splits["test"]) else {},
        "library": None,
        "new_names": [],
    }
    if chosen > 0:
        taken = base.primitive_names if base is not None else []
        names = fresh_names(taken, chosen, list(cfg.names[:chosen]) if cfg.names else None)
        grown = grow_library(
            base,
            trained.model.gap,
            trained,
            names,
            {"dataset": str(cfg.pico.data), "dataset_sha256": dataset.sha256, "run": summary.get("run")},
            cfg.pico.library,
        )
        path = out / "library.pt"
        grown.save(path)
        result.update(library=str(path), new_names=names)
    atomic_write_json(out / "discovery.json", result)
    result["run"] = str(out)
    return result


def _test_figures(summary: dict[str, Any]) -> dict[str, Any]:
    """A candidate's test-split figures, from a fit's summary (empty for a candidate without a PICO fit)."""
    return {
        k: summary["test"][k] for k in ("label_accuracy", "hungarian_accuracy", "action_mse") if k in summary["test"]
    }


#: steps per forward pass of ``--search em``'s error tables (bounds its memory: the dial's train split has ~560k steps)
EM_CHUNK = 16384
#: ``--search em``'s BC of the gap primitives: library pretraining's learning rate and steps per batch, a short patience
EM_LR, EM_BATCH_STEPS, EM_PATIENCE = 1e-3, 256, 3


def _window_mean(E: np.ndarray, lengths: np.ndarray, window: int) -> np.ndarray:
    """``E`` ``(N, P)`` (demos of ``lengths`` steps end to end) averaged over a centred window of ``window`` steps that stops
    at its demo's ends (shorter there); ``window`` 1 returns ``E``."""
    if window == 1:
        return E
    out, start, half = np.empty_like(E), 0, window // 2
    for n in lengths:
        c = np.concatenate([np.zeros((1, E.shape[1]), E.dtype), np.cumsum(E[start : start + n], 0, dtype=np.float64)])
        lo, hi = np.clip(np.arange(n) - half, 0, n), np.clip(np.arange(n) - half + window, 0, n)
        out[start : start + n] = (c[hi] - c[lo]) / (hi - lo)[:, None]
        start += n
    return out


class _EmSearch:
    """``--search em``: hard EM of gap primitives with the library frozen (k-regressions), grown one primitive at a time.

    One PICO model holds the library and ``max_new`` gap primitives; count ``k`` uses the first ``k``. Growing to ``k``:
    the gap primitive is first fit (BC) to the ``em_seed_share`` of the training steps that the library and the ``k - 1``
    earlier gap primitives explain worst (with neither: to every step), the earlier ones to the steps they are closest
    to; then ``em_rounds`` times every training step goes to its closest primitive and each gap primitive is refit to
    its steps. A missing behaviour is where the library's error is largest, so the gap primitive starts on (mostly) one
    behaviour's steps and the reassignment gathers the rest of them; started from random weights inside a PICO fit, a
    gap primitive instead averages several behaviours (docs/results.md, "How many primitives are missing?").
    """

    def __init__(self, cfg: DiscoverConfig, pico_cfg: PicoConfig, dataset: datasets.DemoDataset, train_idx, val_idx):
        seed_everything(cfg.pico.seed, cfg.pico.threads)
        self.cfg = cfg
        self.trained = build_pico(
            dataclasses.replace(pico_cfg, gap_primitives=cfg.max_new),
            dataset,
            make_splits(dataset, cfg.pico.split_seed)["train"],
        )
        t = self.trained

        def flat(idx):  # (states, actions, each demo's length)
            d = sequence_data([dataset.episodes[i] for i in idx], t.features, t.state_norm, t.action_norm)
            return (
                *(torch.from_numpy(np.concatenate(x).astype(np.float32)) for x in (d.states, d.actions)),
                np.array([len(x) for x in d.states]),
            )

        self.train, self.val = flat(train_idx), flat(val_idx)
        self.L = t.model.library.num
        self.bc = dataclasses.replace(pico_cfg, epochs=cfg.em_epochs, lr=EM_LR, patience=EM_PATIENCE, weight_decay=0.0)

    def gap_names(self, k: int) -> list[str]:
        return self.trained.model.gap_names[:k]

    def errors(self, data, k: int) -> np.ndarray:
        """``(N, L + k)``: each step's squared error (mean over action dims, normalized units) of the library and the first ``k`` gap primitives."""
        S, A, _ = data
        out = [np.zeros((0, self.L + k), dtype=np.float32)]
        with torch.no_grad():
            for s, a in zip(S.split(EM_CHUNK), A.split(EM_CHUNK)):
                out.append(
                    ((self.trained.model.primitive_actions(s)[:, : self.L + k] - a[:, None]) ** 2).mean(-1).numpy()
                )
        return np.concatenate(out)

    def assign(self, data, k: int, seed_new: bool) -> np.ndarray:
        """Each step's gap primitive among the first ``k`` (-1 where a library primitive is closest); ``seed_new``: the ``k``-th
        has no fit yet and takes the worst-explained ``em_seed_share`` of the steps."""
        E = _window_mean(self.errors(data, k - 1 if seed_new else k), data[2], self.cfg.em_window)
        y = E.argmin(1) - self.L if E.shape[1] else np.full(len(E), -1)
        if seed_new:
            worst = E.min(1) if E.shape[1] else None
            y[slice(None) if worst is None else worst >= np.quantile(worst, 1.0 - self.cfg.em_seed_share)] = k - 1
        return np.where(y >= 0, y, -1)

    def refit(self, k: int, seed_new: bool) -> None:
        (S, A, _), (Sv, Av, _) = self.train, self.val
        y, yv = self.assign(self.train, k, seed_new), self.assign(self.val, k, seed_new)
        sel, selv = y >= 0, yv >= 0
        train = (S[sel], A[sel], torch.from_numpy(y[sel]))
        val = (Sv[selv], Av[selv], torch.from_numpy(yv[selv])) if selv.any() else train
        train_primitives(
            self.trained,
            self.trained.model.gap,
            self.bc,
            train,
            val,
            None,
            EM_BATCH_STEPS,
            desc=f"em {k} new s{self.cfg.pico.seed}",
        )

    def _fresh(self, j: int) -> None:
        """Random weights for gap primitive ``j`` from a generator seeded by (seed, j): count ``k``'s figures do not depend on --max-new."""
        gap = self.trained.model.gap
        with torch.random.fork_rng():
            torch.manual_seed(self.cfg.pico.seed * 1_000_003 + j)
            new = StackedMLP(1, gap.in_size, gap.hidden, gap.out_size)
        with torch.no_grad():
            for dst, src in zip(list(gap.weights) + list(gap.biases), list(new.weights) + list(new.biases)):
                dst[j].copy_(src[0])

    def grow(self, k: int) -> tuple[dict[str, Any], dict | None]:
        """Fit the ``k``-th gap primitive (call with k = 0 or 1, 2, ... in order); returns the validation figures of
        [`_scores`][trainers.rounds.discovery._scores] with ``score="best"`` and the first ``k`` gap primitives' state dict (None for 0)."""
        if k > 0:
            self._fresh(k - 1)
            self.refit(k, True)
            for _ in range(self.cfg.em_rounds):
                self.refit(k, False)
        return self.score(k)

    def score(self, k: int) -> tuple[dict[str, Any], dict | None]:
        """The validation figures of the library and the first ``k`` gap primitives as they are, and those gap primitives' state dict."""
        E = self.errors(self.val, k)
        names = self.trained.model.primitive_names[: self.L + k]
        shares = np.bincount(E.argmin(1), minlength=len(names)) / max(len(E), 1)
        state = _clone(self.trained.model.gap.select(range(k))) if k else None
        return {"val_mse": float(E.min(1).mean()), "shares": {n: float(x) for n, x in zip(names, shares)}}, state

    def split(self, k: int, j: int) -> tuple[dict[str, Any], dict | None, dict[str, float]]:
        """Reach ``k`` gap primitives by splitting gap primitive ``j`` (of the first ``k - 1``) in two.

        The steps that ``j`` explains best fall into *stretches* (runs of consecutive steps within a demo). The ``k``-th
        gap primitive starts as a copy of ``j``; the stretches are dealt to the two by
        [`_end_state_deal`][trainers.rounds.discovery._end_state_deal] and each is fit to its share; then ``em_rounds``
        times every stretch goes to the one of the two that explains it better (summed error) and both are refit.
        Both halves start from the parent's weights, so neither has to generalize from a few worst-explained steps, as
        a grown one does; the deal decides what they become: from a random deal both stay the average
        (docs/results.md, the dial count).

        Returns [`score`][trainers.rounds.discovery._EmSearch.score]'s figures and the split's figures over the
        validation stretches of ``j``: ``ratio``, how many times better the half that explains a stretch does so than
        the other (the geometric mean of the two halves' summed-error ratio, each stretch weighted by the larger of its
        two errors), which the search compares with ``split_ratio``; and ``own_gain``, ``1 - error_after /
        error_before`` (before: ``j``'s error; after: each stretch under its better half), for the record. Why the ratio,
        not a gain: on the dial (seed 0) a split of two missing digits' average gained 9.6% on its steps and one of a
        single digit 11.3%, while their ratios were 3.5 and 1.5 (docs/results.md, the dial count).
        """
        gap, new = self.trained.model.gap, k - 1
        parts = []  # train, validation: (states, actions, stretch ids) of the steps j explains best
        for data in (self.train, self.val):
            mask = torch.from_numpy(self.assign(data, k - 1, False) == j)
            parts.append((data[0][mask], data[1][mask], _stretch_ids(mask.numpy(), data[2])))
        before = self.errors(parts[1], k - 1)[:, self.L + j]
        with torch.no_grad():
            for w in list(gap.weights) + list(gap.biases):
                w[new].copy_(w[j])
        sides = _end_state_deal([(S.numpy(), A.numpy(), runs, self._features(j, S)) for S, A, runs in parts])

        def halves(part) -> np.ndarray:  # (stretches, 2): each stretch's summed error under j and its copy
            return _stretch_sums(self.errors(part, k)[:, [self.L + j, self.L + new]].astype(np.float64), part[2])

        for r in range(self.cfg.em_rounds + 1):
            if r:  # each stretch to the half that explains it better
                sides = [halves(part).argmin(1)[part[2]] for part in parts]
            train, val = ((S, A, torch.from_numpy(np.where(sd == 1, new, j))) for (S, A, _), sd in zip(parts, sides))
            train_primitives(
                self.trained,
                gap,
                self.bc,
                train,
                val if len(val[0]) else train,
                None,
                EM_BATCH_STEPS,
                desc=f"em split {j} s{self.cfg.pico.seed}",
            )
        halves_v = halves(parts[1])
        after = halves_v.min(1)
        own = 1.0 - float(after.sum()) / float(before.sum()) if len(before) and before.sum() > 0 else 0.0
        return (*self.score(k), {"ratio": _split_ratio(halves_v), "own_gain": own})

    def _features(self, j: int, S: torch.Tensor) -> np.ndarray:
        """Gap primitive ``j``'s last hidden layer at the states ``S`` (a constant 1 appended): the basis in which
        [`_end_state_deal`][trainers.rounds.discovery._end_state_deal] compares its candidate deals."""
        gap = self.trained.model.gap
        h = S if gap.inputs is None else S[:, gap.inputs[j]]
        with torch.no_grad():
            for W, b in gap._layers()[:-1]:
                h = torch.relu(h @ W[j] + b[j])
        return np.concatenate([h.numpy(), np.ones((len(h), 1), np.float32)], 1).astype(np.float64)

    def best(self, k: int) -> tuple[dict[str, Any], dict | None, str | None, dict | None]:
        """The candidate with ``k`` gap primitives: with ``--split`` (and ``k >= 2``) each earlier gap primitive split in
        two ([`split`][trainers.rounds.discovery._EmSearch.split]); the decisive one (ratio >= ``split_ratio``, every
        gap primitive winning ``min_share`` of the steps) of lowest validation MSE is kept; without one, the grown
        candidate ([`grow`][trainers.rounds.discovery._EmSearch.grow]). Returns its figures, state, how it was made
        (``"grow"``, ``"split new_0"``; None for ``k`` 0) and a kept split's figures (else None); ``self.splits``
        holds every split tried."""
        self.splits = {}
        if k == 0:
            return (*self.score(0), None, None)
        if not self.cfg.split or k < 2:
            return (*self.grow(k), "grow", None)
        gap = self.trained.model.gap
        before = _clone(gap)
        kept = None
        for j in range(k - 1):
            gap.load_state_dict(before)
            score, state, figures = self.split(k, j)
            name = self.gap_names(k)[j]
            self.splits[name] = figures
            decisive = figures["ratio"] >= self.cfg.split_ratio
            if decisive and min(score["shares"][g] for g in self.gap_names(k)) >= self.cfg.min_share:
                if kept is None or score["val_mse"] < kept[0]["val_mse"]:
                    kept = (score, state, f"split {name}", figures, _clone(gap))
        if kept is not None:
            gap.load_state_dict(kept[4])
            return kept[:4]
        gap.load_state_dict(before)
        return (*self.grow(k), "grow", None)


def _clone(net: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {n: v.clone() for n, v in net.state_dict().items()}


def _split_ratio(halves: np.ndarray) -> float:
    """``halves`` ``(stretches, 2)``: each stretch's summed error under the two halves of a split. The geometric mean
    of ``larger / smaller`` over the stretches, each weighted by its larger error (1.0: no stretch tells the halves apart)."""
    lo, hi = halves.min(1), halves.max(1)
    keep = hi > 0
    if not keep.any():
        return 1.0
    w = hi[keep]
    return float(np.exp((w * np.log(hi[keep] / np.maximum(lo[keep], 1e-12))).sum() / w.sum()))


def _stretch_sums(E: np.ndarray, runs: np.ndarray) -> np.ndarray:
    """``(stretches, columns)``: the sum of ``E``'s rows over each stretch (``runs``: each row's stretch index)."""
    n = int(runs.max(initial=-1)) + 1
    return np.stack([np.bincount(runs, E[:, c], minlength=n) for c in range(E.shape[1])], 1)


#: ``--split``: principal components of the stretches' end states tried as first deals, and rounds of the cheap EM that scores each
SPLIT_COMPONENTS, SPLIT_RIDGE_ROUNDS = 8, 10


def _end_state_deal(parts) -> list[np.ndarray]:
    """The first deal of a split's stretches between its two halves: for each of ``parts`` (train, validation; each
    ``(states, actions, stretch index of each step, the parent's last hidden layer at each step)``), 0 or 1 per step.

    A behaviour that reaches a goal ends where the features measuring its distance to that goal are near zero
    (the dial's fingertip-to-key vector of the pressed key), so the stretches are described by where they end: the
    log-magnitude of each state feature at a stretch's last step, standardized over the training stretches. The
    signs of the top ``SPLIT_COMPONENTS`` principal components are candidate deals (the component that separates two
    behaviours need not carry the most variance); each is refined by ``SPLIT_RIDGE_ROUNDS`` rounds of a cheap stretch-level
    hard EM of two linear models on the parent's last hidden layer, and the deal whose two models fit the training
    steps best is kept. Each validation stretch goes to the side whose model of that deal fits it better.
    """
    (S, A, runs, X), (_, Av, runs_v, Xv) = parts
    n = int(runs.max(initial=-1)) + 1
    if n < 2:
        return [np.zeros(len(runs), int), np.zeros(len(runs_v), int)]

    G = np.log(np.abs(S[np.r_[runs[1:] != runs[:-1], True]]).astype(np.float64) + 1e-2)
    G = (G - G.mean(0)) / (G.std(0) + 1e-9)
    _, _, vt = np.linalg.svd(G, full_matrices=False)
    Y = A.astype(np.float64)
    ridge = 1e-5 * len(X) * np.eye(X.shape[1])

    def fit(side):
        return [np.linalg.solve(X[side == c].T @ X[side == c] + ridge, X[side == c].T @ Y[side == c]) for c in (0, 1)]

    best = None
    for c in range(min(SPLIT_COMPONENTS, len(vt))):
        side_st = (G @ vt[c] > 0).astype(int)
        for _ in range(SPLIT_RIDGE_ROUNDS):
            models = fit(side_st[runs])
            E = np.stack([((X @ W - Y) ** 2).mean(1) for W in models], 1)
            sums = _stretch_sums(E, runs)
            side_st = sums.argmin(1)
        mse = float(sums.min(1).sum() / len(X))
        if best is None or mse < best[0]:
            best = (mse, side_st, models)
    _, side_st, models = best
    if not len(runs_v):
        return [side_st[runs], np.zeros(0, int)]
    Ev = np.stack([((Xv @ W - Av.astype(np.float64)) ** 2).mean(1) for W in models], 1)
    return [side_st[runs], _stretch_sums(Ev, runs_v).argmin(1)[runs_v]]


def _stretch_ids(mask: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """For the steps where ``mask`` is True (demos of ``lengths`` steps end to end): the index (0, 1, ... in order) of each
    one's stretch of consecutive True steps within its demo."""
    first = np.zeros(len(mask), bool)
    first[np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(int)] = True
    starts = mask & (first | ~np.concatenate([[False], mask[:-1]]))
    return (np.cumsum(starts) - 1)[mask]


def format_discovery(r: dict[str, Any]) -> str:
    """Human-readable lines for a [`discover`][trainers.rounds.discovery.discover] result."""
    lines = [
        f"chosen: {r['reason']}",
        "candidates (validation demos of the train split):",
        "  new  val MSE     change    smallest gap share  accepted  test label acc",
    ]
    for c in r["candidates"]:
        gain = "-" if c["gain"] is None else f"{-c['gain']:+.1%}"
        share = "-" if c["gap_min_share"] is None else f"{c['gap_min_share']:.1%}"
        acc = c["test"].get("label_accuracy")
        lines.append(
            f"  {c['new']:<4d} {c['val_mse']:<10.5g} {gain:<9s} {share:<19s} {'yes' if c['accepted'] else 'no':<9s} "
            + ("-" if acc is None else f"{acc:.4f}")
        )
    t = r.get("test") or {}
    if "label_accuracy" in t:
        lines.append(
            f"chosen model on the test split: label accuracy {t['label_accuracy']:.4f}, hungarian {t['hungarian_accuracy']:.4f}, "
            f"action MSE {t['action_mse']:.5f}"
        )
    lines.append(f"model: {r['model']}")
    lines.append(
        f"library: {r['library']} (gap primitives {r['new_names']})"
        if r["library"]
        else "library: nothing new found, no library written"
    )
    return "\n".join(lines)


def library_lines(lib: TrainedModel, path: Any) -> list[str]:
    """``pico-train library show``: the version and each primitive's provenance."""
    rec = library_record(lib, path)
    lines = [
        f"{path}: library version {rec['version']} of {lib.env_id}, {lib.model.num} primitive(s), feature set {lib.features.name!r}"
        + (f", derived from {rec['parent']}" if rec.get("parent") else "")
    ]
    for p in rec["primitives"]:
        sha = (p.get("dataset_sha256") or "")[:12]
        lines.append(
            f"  {p['name']:<12s} v{p['version']}  {p['origin']:<10s}  data {p.get('dataset')} ({sha or 'no hash'})  run {p.get('run')}"
        )
    return lines


def split_gain(
    dataset: datasets.DemoDataset,
    group: Sequence[str],
    hidden: Sequence[int],
    epochs: int = 15,
    seed: int = 0,
    val_fraction: float = 0.2,
    batch_size: int = 256,
    features: str | None = None,
) -> dict[str, Any]:
    """Would reconstruction ever ask for ``group``'s primitives as separate networks? (``research/count_probe.py``)

    With the ground-truth labels, fits (a) one MLP of hidden sizes ``hidden`` to every step of the primitives in
    ``group`` and (b) one such MLP per primitive to its own steps; both by plain MSE regression (Adam, lr 1e-3,
    ``epochs`` passes) on the train split's demos minus ``val_fraction`` of them, scored on those validation demos.
    Returns ``merged`` and ``separate`` (validation MSE over the group's steps, normalized action units: the
    separate fits' errors pooled step by step), their ``gain`` ``1 - separate / merged`` (what one more primitive
    could at best remove from the reconstruction error of these steps; ``discover`` asks for its ``margin`` of the
    error over *all* steps), and each primitive's ``steps`` (training) and ``own_mse``.

    This is an upper bound on what any reconstruction criterion can see: when one network fits the merged steps about
    as well as separate ones (gain near 0), the data do not say that the group is several behaviours.
    """
    require_labels(dataset, "the split-gain probe", "it fits each primitive on its ground-truth steps")
    names = dataset.primitive_names
    unknown = [g for g in group if g not in names]
    if unknown or len(set(group)) < 2:
        raise ValueError(
            f"the group must name 2 or more distinct primitives of {dataset.source or 'the dataset'} ({names}); got {list(group)}"
        )
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"epochs must be an integer >= 1, got {epochs!r}")
    train_idx, val_idx = split_train_val(make_splits(dataset, None)["train"], val_fraction, seed)
    if len(val_idx) == 0:
        raise ValueError(f"val_fraction {val_fraction} of {len(train_idx)} training demos leaves no validation demo")
    feats = resolve_features(dataset, features or default_feature_set(dataset.env_id))
    tr, va = [dataset.episodes[i] for i in train_idx], [dataset.episodes[i] for i in val_idx]
    s_norm, a_norm = fit_state_normalizer(feats, tr), Normalizer.fit([e.actions for e in tr])
    (S, A, Y), (Sv, Av, Yv) = (
        [np.concatenate(x) for x in (d.states, d.actions, d.labels)]
        for d in (sequence_data(tr, feats, s_norm, a_norm), sequence_data(va, feats, s_norm, a_norm))
    )
    ks = [names.index(g) for g in group]

    def fit(keep: np.ndarray, keep_val: np.ndarray, what: Sequence[str]) -> np.ndarray:
        """Per-step squared errors (mean over action dims) on the validation steps ``keep_val`` of a net fit on ``keep``."""
        if not keep.any() or not keep_val.any():
            raise ValueError(
                f"no {'training' if not keep.any() else 'validation'} step is labeled {list(what)}: nothing to fit or score"
            )
        torch.manual_seed(seed)
        rng = np.random.default_rng(seed)
        net = mlp(S.shape[1], hidden, A.shape[1])
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)
        s, a = torch.as_tensor(S[keep], dtype=torch.float32), torch.as_tensor(A[keep], dtype=torch.float32)
        for _ in range(epochs):
            order = torch.as_tensor(rng.permutation(len(s)))
            for b in order.split(batch_size):
                loss = ((net(s[b]) - a[b]) ** 2).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
        with torch.no_grad():
            pred = net(torch.as_tensor(Sv[keep_val], dtype=torch.float32)).numpy()
        return ((pred - Av[keep_val]) ** 2).mean(-1)

    in_group = np.isin(Yv, ks)
    merged = fit(np.isin(Y, ks), in_group, group)
    own = {names[k]: fit(Y == k, Yv == k, [names[k]]) for k in ks}
    separate = np.concatenate(list(own.values()))
    m, sep = float(merged.mean()), float(separate.mean())
    return {
        "group": list(group),
        "hidden": list(hidden),
        "merged": m,
        "separate": sep,
        "gain": 1.0 - sep / m if m > 0 else 0.0,
        "steps": {names[k]: int((Y == k).sum()) for k in ks},
        "own_mse": {n: float(e.mean()) for n, e in own.items()},
        "val_steps": int(in_group.sum()),
        "seed": seed,
        "epochs": epochs,
    }
