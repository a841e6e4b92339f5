"""Compare an experiment's rows in a new sweep with the rows recorded at an earlier commit.

    python scripts/compare_recorded.py husky-table --old 559141f            # results/husky-table/runs.json now vs then
    python scripts/compare_recorded.py all --old 559141f --new results

For every row (a run name without its seed, e.g. ``pico`` of ``pico/s0``) it prints the headline figure of
each seed then and now: label accuracy and decoded boundary F1 of a fit, success of a rollout or an expert,
the chosen count of a discovery search. A row is flagged ``MOVED`` when its new mean lies outside the
recorded seeds' range (min..max), the seed spread a reader of the old table saw; a row with one recorded seed
has no spread and is flagged when it differs at all. Each side names the data files' sha256 and the code
its rows record, so a move can be traced to a data file, the code or the machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

EXPERIMENTS = (
    "husky-table",
    "taco-tuning",
    "husky-discovery",
    "dial-table",
    "closed-loop",
    "disturbances",
    "husky-count",
    "dial-count",
    "library-growth",
    "latent",
)


def _load(exp: str, new: Path | None, old_rev: str | None) -> list[dict]:
    """The ``runs.json`` rows of ``exp``: from the folder ``new``, or from git at ``old_rev``."""
    if new is not None:
        path = new / exp / "runs.json"
        return json.loads(path.read_text()) if path.is_file() else []
    try:
        text = subprocess.run(
            ["git", "show", f"{old_rev}:results/{exp}/runs.json"], check=True, capture_output=True, text=True
        ).stdout
    except subprocess.CalledProcessError:
        return []
    return json.loads(text)


def _figures(result: dict) -> dict[str, float]:
    """The headline figures of one run's result (absent ones left out)."""
    out: dict[str, float] = {}
    test = result.get("test") or {}
    if "label_accuracy" in test:
        out["label accuracy %"] = 100.0 * test["label_accuracy"]
    f1 = ((test.get("decoded") or {}).get("boundary_f1") or {}).get("f1")
    if f1 is not None:
        out["decoded F1"] = f1
    if "success_rate" in result:
        out["success %"] = 100.0 * result["success_rate"]
    if "chosen" in result:
        out["count"] = float(result["chosen"])
    return out


def _rows(runs: list[dict]) -> dict[str, dict[str, dict[int, float]]]:
    """row -> figure -> seed -> value."""
    rows: dict[str, dict[str, dict[int, float]]] = defaultdict(lambda: defaultdict(dict))
    for r in runs:
        name, _, seed = r["name"].rpartition("/s")
        if not seed.isdigit():
            name, seed = r["name"], "0"
        for k, v in _figures(r.get("result") or {}).items():
            rows[name][k][int(seed)] = v
    return rows


def _provenance(runs: list[dict]) -> str:
    data = sorted({(r.get("result") or {}).get("params", {}).get("data_sha256", "")[:12] for r in runs} - {""})
    code = sorted({((r.get("result") or {}).get("code") or {}).get("tree", "not recorded") for r in runs})
    return f"data {', '.join(data) or '-'}; code {', '.join(code)}"


def compare(old_runs: list[dict], new_runs: list[dict]) -> tuple[list[str], int]:
    """One line per (row, figure): the recorded and the new per-seed values; and how many moved beyond their spread."""
    old, now = _rows(old_runs), _rows(new_runs)
    lines, moved = [], 0
    show = lambda d: " / ".join(f"{d[s]:.4g}" for s in sorted(d)) or "-"  # noqa: E731
    for name in sorted(set(old) | set(now)):
        for fig in sorted(set(old.get(name, {})) | set(now.get(name, {}))):
            a, b = old.get(name, {}).get(fig, {}), now.get(name, {}).get(fig, {})
            flag = ""
            if a and b:
                mean = sum(b.values()) / len(b)
                lo, hi = min(a.values()), max(a.values())
                if not lo - 1e-9 <= mean <= hi + 1e-9:
                    flag, moved = f"  MOVED (new mean {mean:.4g} outside {lo:.4g}..{hi:.4g})", moved + 1
            lines.append(f"- {name} [{fig}]: recorded {show(a)} | new {show(b)}{flag}")
    return lines, moved


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("experiments", nargs="+", help=f"experiment names, or all ({', '.join(EXPERIMENTS)})")
    p.add_argument(
        "--old", required=True, help="the git revision whose committed results/*/runs.json are the recorded rows"
    )
    p.add_argument(
        "--new", type=Path, default=Path("results"), help="the folder holding the new sweep's <experiment>/runs.json"
    )
    args = p.parse_args(argv)
    names = EXPERIMENTS if args.experiments == ["all"] else args.experiments
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        p.error(f"unknown experiment(s) {unknown}; known: {', '.join(EXPERIMENTS)}")
    moved = 0
    for exp in names:
        old_runs, new_runs = _load(exp, None, args.old), _load(exp, args.new, None)
        print(
            f"\n## {exp}\nrecorded ({args.old}): {len(old_runs)} runs, {_provenance(old_runs)}\n"
            f"new ({args.new}): {len(new_runs)} runs, {_provenance(new_runs)}"
        )
        lines, n = compare(old_runs, new_runs)
        print("\n".join(lines))
        moved += n
    print(f"\n{moved} row figure(s) moved beyond their recorded seed spread")
    return 0


if __name__ == "__main__":
    sys.exit(main())
