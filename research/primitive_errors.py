"""Which labeled behaviour does each primitive of a library reproduce? (docs/results.md, under the dial-count block)

For every ground-truth primitive of a labeled dataset, prints its share of the steps of a split, the mean squared
action error (normalized action units, as ``discover`` scores them) over those steps of the library's primitive with
the same name (``own``) and of every primitive whose name is not a label of the data (the discovered ones, ``new_0``
...), the error of the closest primitive at each step (``closest``), and the share of the steps on which each
discovered primitive is the closest. A discovered primitive that learned one missing behaviour has an error near the
``own`` errors of the others on that behaviour's steps and a large one elsewhere; one that averages two behaviours
is about equally poor on both.

    python research/primitive_errors.py LIBRARY data/dial.npz

LIBRARY: a grown library, e.g. ``results/runs/<a dial-count search job>/search/library.pt`` of
``pico-train experiment dial-count``.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from pico_gym import datasets
from trainers.core.checkpoint import CheckpointError
from trainers.core.data import make_splits, require_labels, sequence_data
from trainers.methods.library import check_library_fits, load_library


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("library", help="a library file (library.pt, library.vN.pt) or a pretrain run folder")
    p.add_argument("data", help="a labeled dataset (.npz, or a Minari id with --minari-root)")
    p.add_argument(
        "--split",
        choices=("train", "test"),
        default="test",
        help="the dataset split whose steps are scored (default test)",
    )
    p.add_argument("--minari-root", default=None)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    try:
        lib = load_library(a.library)
        ds = datasets.load_any(a.data, a.minari_root)
        check_library_fits(lib, a.library, ds)
        require_labels(ds, "primitive_errors.py", "it scores the primitives on each labeled behaviour's steps")
    except (OSError, ValueError, KeyError, CheckpointError) as e:
        print(f"primitive_errors: {e}", file=sys.stderr)
        return 2
    eps = [ds.episodes[i] for i in make_splits(ds, None)[a.split]]
    d = sequence_data(eps, lib.features, lib.state_norm, lib.action_norm)
    S, A, Y = (np.concatenate(x) for x in (d.states, d.actions, d.labels))
    with torch.no_grad():
        err = ((lib.model(torch.from_numpy(S.astype(np.float32))).numpy() - A[:, None]) ** 2).mean(
            -1
        )  # (steps, primitives)
    names, labels = lib.primitive_names, ds.primitive_names
    new = [j for j, n in enumerate(names) if n not in labels]
    closest = err.argmin(1)
    print(f"{a.library} on {a.data} ({a.split} split: {len(eps)} demos, {len(S)} steps, sha256 {ds.sha256[:12]})")
    print(
        "| behaviour | steps | own | "
        + " | ".join(names[j] for j in new)
        + " | closest | "
        + " | ".join(f"{names[j]} closest" for j in new)
        + " |"
    )
    print("|---" * (4 + 2 * len(new)) + "|")
    for k, label in enumerate(labels):
        m = Y == k
        if not m.any():
            continue
        own = f"{err[m, names.index(label)].mean():.3f}" if label in names else "-"
        print(
            f"| {label} | {m.mean():.1%} | {own} | "
            + " | ".join(f"{err[m, j].mean():.3f}" for j in new)
            + f" | {err[m].min(1).mean():.3f} | "
            + " | ".join(f"{(closest[m] == j).mean():.0%}" for j in new)
            + " |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
