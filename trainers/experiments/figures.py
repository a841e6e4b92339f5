"""The experiment runner's figures (matplotlib, headless Agg backend), each written atomically as a PNG.

Every function takes results as the jobs saved them (``None`` for a run that
has not completed: it is left out) and returns the path written, or None when
there was nothing to draw.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from pico_gym.files import atomic_write

__all__ = ["bars", "count_curves", "label_traces", "latent", "recovery_traces", "segment_strips", "success_bars"]


def _plt():
    """pyplot on the headless Agg backend, imported when a figure is drawn (not when the experiments are defined)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker  # noqa: F401  (count_curves' integer ticks)

    return plt


def _save(fig, path: Path) -> Path:
    plt = _plt()
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda f: fig.savefig(f, dpi=110, bbox_inches="tight", format="png"))
    plt.close(fig)
    return path


def label_traces(runs: dict[str, dict[str, Any] | None], path: Path, title: str) -> Path | None:
    """The paper's Figure 3: ground truth and each model's predicted primitive over the steps of one test demo."""
    plt = _plt()
    runs = {k: r for k, r in runs.items() if r is not None and "trace" in r}
    if not runs:
        return None
    first = next(iter(runs.values()))
    names = first["primitive_names"]
    rows = [("ground truth", np.asarray(first["trace"]["truth"]))] + [
        (k, np.asarray(r["trace"]["pred"])) for k, r in runs.items()
    ]
    fig, axes = plt.subplots(len(rows), 1, figsize=(9, 0.9 + 0.75 * len(rows)), sharex=True, squeeze=False)
    cmap = plt.get_cmap("tab10")
    for ax, (name, y) in zip(axes[:, 0], rows):
        ax.step(np.arange(len(y)), y, where="post", color="black" if name == "ground truth" else cmap(1), lw=1.4)
        ax.set_yticks(
            range(len(names)), names if len(names) <= 4 else [n.replace("press_", "") for n in names], fontsize=7
        )
        ax.set_ylim(-0.5, len(names) - 0.5)
        ax.set_ylabel(name, rotation=0, ha="right", va="center", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    axes[-1, 0].set_xlabel(f"step of test demo {first['trace']['episode']}")
    axes[0, 0].set_title(title, fontsize=9)
    return _save(fig, path)


def segment_strips(envs: dict[str, dict[str, dict[str, Any] | None]], path: Path, title: str) -> Path | None:
    """One test demo per env: the ground truth, then each method's decoded segments (raw labels where it has no
    decoder) as colour strips, one colour per true primitive (grey: a primitive matched to no label)."""
    plt = _plt()
    envs = {e: {k: r for k, r in runs.items() if r is not None and "trace" in r} for e, runs in envs.items()}
    envs = {e: runs for e, runs in envs.items() if runs}
    if not envs:
        return None
    n_rows = sum(len(runs) + 1 for runs in envs.values())
    fig, axes = plt.subplots(n_rows, 1, figsize=(9, 0.6 + 0.32 * n_rows), squeeze=False)
    cmap = plt.get_cmap("tab10")
    row = 0
    for env, runs in envs.items():
        first = next(iter(runs.values()))
        strips = [(f"{env}: ground truth", first["trace"]["truth"])]
        strips += [(k, r["trace"].get("decoded", r["trace"]["pred"])) for k, r in runs.items()]
        for name, labels in strips:
            y = np.asarray(labels)
            colours = np.array([cmap(v % 10) if v >= 0 else (0.6, 0.6, 0.6, 1.0) for v in y])[None]
            ax = axes[row, 0]
            ax.imshow(colours, aspect="auto", interpolation="nearest")
            ax.set_yticks([])
            ax.set_xticks([])
            ax.set_ylabel(name, rotation=0, ha="right", va="center", fontsize=7)
            row += 1
    axes[-1, 0].set_xlabel("step")
    axes[0, 0].set_title(title, fontsize=9)
    return _save(fig, path)


def _mean_std(v: list[float | None]) -> tuple[float, float]:
    a = np.asarray([x for x in v if x is not None], dtype=np.float64)
    return (float(a.mean()), float(a.std())) if len(a) else (np.nan, 0.0)


def bars(settings: dict[str, tuple[list[float | None], list[float | None]]], path: Path, title: str) -> Path | None:
    """Figure 4: label accuracy and action MSE per setting, mean with std error bars over seeds."""
    plt = _plt()
    if not any(x is not None for acc, _ in settings.values() for x in acc):
        return None
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.2))
    names = list(settings)
    x = np.arange(len(names))
    for ax, i, label in ((a1, 0, "label accuracy (%)"), (a2, 1, "action MSE")):
        ms = [_mean_std(v[i]) for v in settings.values()]
        scale = 100.0 if i == 0 else 1.0
        ax.bar(
            x, [m * scale for m, _ in ms], yerr=[s * scale for _, s in ms], capsize=4, color=plt.get_cmap("tab10")(i)
        )
        ax.set_xticks(x, [n.split(" (")[0] for n in names], rotation=20, ha="right", fontsize=8)
        ax.set_ylabel(label)
        if i == 0:
            ax.set_ylim(0, 100)
    fig.suptitle(title, fontsize=9)
    return _save(fig, path)


def success_bars(groups: dict[str, dict[str, list[float | None]]], path: Path, title: str) -> Path | None:
    """Closed-loop success per policy (``groups``: panel -> bar label -> success per seed), one panel per env, mean with
    std error bars over seeds; a policy with no complete seed gets no bar, and each label keeps its colour in every panel."""
    plt = _plt()
    groups = {env: {n: v for n, v in g.items() if any(x is not None for x in v)} for env, g in groups.items()}
    if not any(groups.values()):
        return None
    colours = {
        n: plt.get_cmap("tab10")(j % 10) for j, n in enumerate(dict.fromkeys(n for g in groups.values() for n in g))
    }
    width = max(4.5, 0.95 * max(len(g) for g in groups.values()) + 0.5)  # inches a panel: room for each bar's label
    fig, axes = plt.subplots(1, len(groups), figsize=(width * len(groups), 3.6), squeeze=False)
    for ax, (env, g) in zip(axes[0], groups.items()):
        ms = [_mean_std(v) for v in g.values()]
        x = np.arange(len(g))
        ax.bar(x, [100 * m for m, _ in ms], yerr=[100 * s for _, s in ms], capsize=4, color=[colours[n] for n in g])
        ax.set_xticks(x, [textwrap.fill(n, 9) for n in g], fontsize=7)
        ax.set_ylim(0, 105)
        ax.set_ylabel("success (%)")
        ax.set_title(env, fontsize=9)
    fig.suptitle(title, fontsize=9)
    return _save(fig, path)


def latent(result: dict[str, Any] | None, path: Path) -> Path | None:
    """Figure 5: the metacontroller's hidden states in 2-D (PCA, and t-SNE when computed), coloured by ground-truth primitive."""
    plt = _plt()
    if result is None:
        return None
    panels = [("PCA", np.asarray(result["pca"]))] + (
        [("t-SNE", np.asarray(result["tsne"]))] if "tsne" in result else []
    )
    y = np.asarray(result["labels"])
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 4), squeeze=False)
    for ax, (name, z) in zip(axes[0], panels):
        for k, n in enumerate(result["primitive_names"]):
            sel = y == k
            ax.scatter(z[sel, 0], z[sel, 1], s=3, alpha=0.5, label=n, color=plt.get_cmap("tab10")(k))
        ax.set_title(f"{name} of the metacontroller states", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0, 0].legend(markerscale=4, fontsize=8)
    return _save(fig, path)


def recovery_traces(traces: dict[str, dict[str, Any] | None], path: Path, title: str) -> Path | None:
    """Per disturbance, one closed-loop episode: the primitive the expert needs (shadowing the policy) and the one PICO runs,
    with the disturbance's step marked: does PICO go back to an earlier primitive when the task needs it?"""
    plt = _plt()
    traces = {k: t for k, t in traces.items() if t is not None}
    if not traces:
        return None
    fig, axes = plt.subplots(len(traces), 1, figsize=(9, 1.3 + 1.6 * len(traces)), squeeze=False)
    for ax, (name, t) in zip(axes[:, 0], traces.items()):
        names = t["primitive_names"]
        steps = np.arange(len(t["policy"]))
        ax.step(steps, t["expert"], where="post", color="black", lw=2.2, alpha=0.35, label="expert needs")
        ax.step(steps, t["policy"], where="post", color=plt.get_cmap("tab10")(1), lw=1.2, label="PICO runs")
        if t["disturbed_at"] is not None:
            ax.axvline(t["disturbed_at"], color="red", ls="--", lw=1, label="disturbance")
        ax.set_yticks(
            range(len(names)), names if len(names) <= 4 else [n.replace("press_", "") for n in names], fontsize=7
        )
        ax.set_title(f"{name}: env seed {t['seed']}, {'success' if t['success'] else 'failure'}", fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="upper left")
    axes[-1, 0].set_xlabel("step")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def count_curves(cases: dict[str, tuple[int, list[dict[str, Any] | None]]], path: Path, title: str) -> Path | None:
    """Discovery: each case's validation MSE against the number of gap primitives tried (one line per seed, log scale),
    the chosen count circled and the true count shaded."""
    plt = _plt()
    cases = {k: (true, [r for r in runs if r is not None]) for k, (true, runs) in cases.items()}
    cases = {k: v for k, v in cases.items() if v[1]}
    if not cases:
        return None
    fig, axes = plt.subplots(1, len(cases), figsize=(2.6 * len(cases), 2.6), squeeze=False)
    cmap = plt.get_cmap("tab10")
    for ax, (name, (true, runs)) in zip(axes[0], cases.items()):
        ax.axvspan(true - 0.3, true + 0.3, color="0.9", zorder=0)
        for i, r in enumerate(runs):
            n = [c["new"] for c in r["candidates"]]
            mse = [c["val_mse"] for c in r["candidates"]]
            ax.plot(n, mse, "-o", ms=3, lw=1, color=cmap(i % 10))
            if r["chosen"] in n:
                ax.plot([r["chosen"]], [mse[n.index(r["chosen"])]], "o", ms=9, mfc="none", color=cmap(i % 10))
        ax.set_yscale("log")
        ax.set_title(name, fontsize=8)
        ax.set_xlabel("gap primitives", fontsize=8)
        ax.xaxis.set_major_locator(plt.matplotlib.ticker.MaxNLocator(integer=True))  # counts are whole numbers
        ax.tick_params(which="both", labelsize=7)  # a log axis within one decade labels its minor ticks
    axes[0, 0].set_ylabel("validation MSE (normalized)", fontsize=8)
    fig.suptitle(title + " (grey: true count; circled: chosen)", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def learning_curves(runs: dict[str, list[dict[str, Any]]], path: Path, metrics: list[str] | None = None) -> Path | None:
    """The training curves of one or more runs (``runs``: label -> its metrics.jsonl records), one panel per metric
    (default: the training loss and every validation figure, not the timings), one line per run, against the epoch."""
    plt = _plt()
    if not any(runs.values()):
        return None
    if metrics is None:
        keys = dict.fromkeys(
            k
            for recs in runs.values()
            for r in recs
            for k in r
            if k == "train_loss" or (k.startswith("val_") and not k.endswith("_s"))
        )
        metrics = list(keys)
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.6 * len(metrics), 3.0), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        for label, recs in runs.items():
            pts = [(r["epoch"], r[metric]) for r in recs if isinstance(r.get(metric), (int, float))]
            if pts:
                ax.plot(*zip(*pts), marker="o", ms=2.5, lw=1.2, label=label)
        ax.set_title(metric, fontsize=9)
        ax.set_xlabel("epoch")
        if metric.endswith(("mse", "loss")) and all(
            v > 0 for recs in runs.values() for r in recs for v in [r.get(metric, 1)] if isinstance(v, (int, float))
        ):
            ax.set_yscale("log")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)
