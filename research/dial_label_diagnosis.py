"""Where a dial labeler loses: test label accuracy by DART noise level and by steps since the target changed.

    python research/dial_label_diagnosis.py RUN [RUN ...]

RUN: a dial PICO run folder or checkpoint (``pico-train fit data/dial.npz --library runs/LIB ... --name NAME`` makes
``runs/NAME``).

For each PICO checkpoint (its dataset and test split, as ``pico-train eval``
uses them) it prints the label accuracy on all test steps, by the demo's DART
noise level, and by 5-step bins after each new target digit (the first bin
holds the step on which the previous key press registered). A causal model
cannot know the next digit before the arm shows it (the paper state has no
task), so the first bins are where it loses. The figures it printed were in earlier versions of docs/results.md (git history).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch


def diagnose(run: str, bins: int = 8, width: int = 5) -> dict:
    from pico_gym import datasets
    from trainers.core.checkpoint import TrainedModel
    from trainers.core.data import make_splits
    from trainers.core.evaluation import label_mapping, predict_episodes

    tm = TrainedModel.load(run)
    ds = datasets.load(tm.config["data"])
    test = [ds.episodes[i] for i in make_splits(ds, tm.config.get("split_seed"))["test"]]
    mapping = label_mapping(tm)
    preds = predict_episodes(tm, test)
    by_noise: dict[float, list[np.ndarray]] = {}
    by_bin = [[] for _ in range(bins + 1)]
    for e, p in zip(test, preds):
        pred = np.array([mapping.get(int(k), -1) for k in p["lam"].argmax(-1)])
        ok = pred == e.primitives
        by_noise.setdefault(float(e.noise_level), []).append(ok)
        since = np.zeros(len(ok), dtype=int)
        for t in range(1, len(ok)):
            since[t] = 0 if e.primitives[t] != e.primitives[t - 1] else since[t - 1] + 1
        switches = np.nonzero(e.primitives[1:] != e.primitives[:-1])[0]
        if len(switches) == 0:
            continue
        for t in range(
            switches[0] + 1, len(ok)
        ):  # after the first switch only: the first press starts from the home pose
            by_bin[min(since[t] // width, bins)].append(ok[t])
    everything = np.concatenate([o for v in by_noise.values() for o in v])
    return {
        "run": run,
        "accuracy": float(everything.mean()),
        "by_noise": {k: float(np.concatenate(v).mean()) for k, v in sorted(by_noise.items())},
        "by_bin": [float(np.mean(b)) if b else float("nan") for b in by_bin],
        "width": width,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="PICO run folders or checkpoints")
    a = p.parse_args()
    torch.set_num_threads(1)
    for run in a.runs:
        r = diagnose(run)
        w = r["width"]
        print(f"{r['run']}: test label accuracy {r['accuracy']:.4f}")
        print("  by DART noise level: " + ", ".join(f"{k:g}: {v:.4f}" for k, v in r["by_noise"].items()))
        labels = [f"{i * w}-{i * w + w - 1}" for i in range(len(r["by_bin"]) - 1)] + [f">={(len(r['by_bin']) - 1) * w}"]
        print(
            "  by steps since the target changed: "
            + ", ".join(f"{lab}: {v:.3f}" for lab, v in zip(labels, r["by_bin"]))
        )


if __name__ == "__main__":
    main()
