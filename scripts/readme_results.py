"""Write the README's results table from the runner's tables (``results/<experiment>/table.csv``).

    python scripts/readme_results.py            # rewrite the block between the README's results markers
    python scripts/readme_results.py --check    # exit 1 if the README's block is not what the tables give

Every figure is a mean over the seeds of a row of docs/results.md (the same CSV the runner wrote with it), so the
README never holds a number its blocks do not. A row the tables lack is shown as ``-``; a row whose figures are all
missing is left out.
"""

from __future__ import annotations

import argparse
import csv
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- results summary -->", "<!-- /results summary -->"


class Tables:
    """The rows of every ``results/<experiment>/table.csv``, looked up by experiment, a column and its value."""

    def __init__(self, results: Path):
        self.rows: dict[str, list[dict[str, str]]] = {}
        for f in sorted(results.glob("*/table.csv")):
            with f.open(newline="") as fh:
                self.rows[f.parent.name] = list(csv.DictReader(fh))

    def row(
        self, exp: str, key: str, value: str, env: str | None = None, prefix: bool = False
    ) -> dict[str, str] | None:
        for r in self.rows.get(exp, []):
            v = r.get(key, "")
            if (v.startswith(value) if prefix else v == value) and (env is None or r.get("env") == env):
                return r
        return None

    def mean(self, exp: str, key: str, value: str, column: str, env: str | None = None, prefix: bool = False) -> str:
        """The column's value without its spread (``99.6 +- 0.1%`` -> ``99.6%``), or ``-``."""
        r = self.row(exp, key, value, env, prefix)
        text = (r or {}).get(column, "").strip()
        if not text or text == "-":
            return "-"
        m = re.match(r"^([-+0-9.eE]+)\s*\+-\s*[-+0-9.eE]+(%?)$", text)
        return f"{m.group(1)}{m.group(2)}" if m else text

    def lowest_seed(self, exp: str, key: str, value: str, column: str = "per seed (label accuracy, %)") -> float | None:
        r = self.row(exp, key, value)
        vals = [float(x) for x in ((r or {}).get(column) or "").split(" / ") if x.strip() not in ("", "-")]
        return min(vals) if vals else None

    def right_counts(self, exp: str) -> str:
        """``11 of 15`` from the count table's title."""
        for r in self.rows.get(exp, []):
            m = re.search(r"right count in (\d+ of \d+)", r.get("table", ""))
            if m:
                return m.group(1)
        return "-"


def summary(results: Path) -> str:
    """The README's results table (markdown) from the tables in ``results``."""
    t = Tables(results)
    acc = "label accuracy"
    h = lambda method, **kw: t.mean("husky-table", "method", method, acc, **kw)  # noqa: E731
    d = lambda method, **kw: t.mean("dial-table", "method", method, acc, **kw)  # noqa: E731
    hp = lambda method: t.mean("husky-table", "method", method, "paper label accuracy")  # noqa: E731
    dp = lambda method: t.mean("dial-table", "method", method, "paper label accuracy")  # noqa: E731
    s = lambda exp, env, policy, **kw: t.mean(exp, "policy", policy, "success", env=env, **kw)  # noqa: E731
    low = [v for v in (t.lowest_seed("husky-table", "method", m) for m in ("CTC (MLP)", "CTC (RNN)")) if v is not None]
    ctc_low = f" (some seeds {min(low):.1f}%)" if low and min(low) < 10 else ""
    grip = "PICO (husky-closed-loop-grip) trained on drop demos"
    f1 = lambda exp, method: t.mean(exp, "method", method, "decoded boundary F1")  # noqa: E731
    # (label, paper, the template of our figures, the figures); a row whose figures are all "-" is left out
    rows = [
        ("**Husky, label accuracy** (Table I)", "", "", None),
        ("PICO, frozen library", hp("PICO (frozen library)"), "{}", [h("PICO (frozen library)")]),
        (
            "TACO MLP / RNN",
            f"{hp('TACO (MLP)')} / {hp('TACO (RNN)')}",
            "{} / {} (tuned std: {} / {})",
            [
                h("TACO (MLP)"),
                h("TACO (RNN)"),
                h("TACO (MLP), action std", prefix=True),
                h("TACO (RNN), action std", prefix=True),
            ],
        ),
        (
            "CTC MLP / RNN",
            f"{hp('CTC (MLP)')} / {hp('CTC (RNN)')}",
            "{} / {}" + ctc_low,
            [h("CTC (MLP)"), h("CTC (RNN)")],
        ),
        ("**Dial, label accuracy** (Table II)", "", "", None),
        (
            "PICO causal / bidirectional",
            f"{dp('PICO causal (the policy)')} / {dp('PICO bidirectional (offline)')}",
            "{} / {}",
            [d("PICO causal (the policy)"), d("PICO bidirectional (offline)")],
        ),
        ("TACO MLP / RNN", f"{dp('TACO (MLP)')} / {dp('TACO (RNN)')}", "{} / {}", [d("TACO (MLP)"), d("TACO (RNN)")]),
        ("CTC MLP / RNN", f"{dp('CTC (MLP)')} / {dp('CTC (RNN)')}", "{} / {}", [d("CTC (MLP)"), d("CTC (RNN)")]),
        ("**Segmentation, decoded boundary F1** (within 5 steps)", "", "", None),
        (
            "Husky PICO / dial PICO bidirectional / causal",
            "-",
            "{} / {} / {}",
            [
                f1("husky-table", "PICO (frozen library)"),
                f1("dial-table", "PICO bidirectional (offline)"),
                f1("dial-table", "PICO causal (the policy)"),
            ],
        ),
        ("**Closed-loop success** (100 episodes per seed)", "", "", None),
        (
            "Husky: PICO / TACO MLP / BC",
            "-",
            "{} / {} / {}",
            [s("closed-loop", "husky", p, prefix=True) for p in ("PICO", "TACO (MLP)", "plain BC")],
        ),
        (
            "Dial: PICO / TACO MLP / BC",
            "-",
            "{} / {} / {}",
            [s("closed-loop", "dial", p, prefix=True) for p in ("PICO", "TACO (MLP)", "plain BC")],
        ),
        (
            "Husky, cube dropped: PICO (`husky-closed-loop-grip`) trained on demos, half with a drop",
            "-",
            "{} (expert {})",
            [s("disturbances", "husky/drop", grip, prefix=True), s("disturbances", "husky/drop", "scripted expert")],
        ),
        (
            "Dial, arm pushed / keys re-shuffled: PICO",
            "-",
            "{} / {}",
            [
                s("disturbances", "dial/impulse", "PICO", prefix=True),
                s("disturbances", "dial/reshuffle", "PICO", prefix=True),
            ],
        ),
        ("**Discovery**", "", "", None),
        (
            "Husky, reach / grasp / lift replaced by a gap primitive (Figure 4), label accuracy",
            "~96%",
            "{} / {} / {}",
            [t.mean("husky-discovery", "method", f"{p} missing", acc, prefix=True) for p in ("reach", "grasp", "lift")],
        ),
        (
            "right count of missing primitives",
            "- (given)",
            "Husky {}, dial {}",
            [t.right_counts("husky-count"), t.right_counts("dial-count")],
        ),
    ]
    out = ["| | paper | pico_gym |", "|---|---|---|"]
    for label, paper, template, figures in rows:
        if figures is None:
            out.append(f"| {label} | | |")
        elif any(v != "-" for v in figures):
            out.append(f"| {label} | {paper} | {template.format(*figures)} |")
    # a heading left without rows under it goes too
    keep = [
        r
        for i, r in enumerate(out)
        if not (r.endswith("| | |") and (i + 1 == len(out) or out[i + 1].endswith("| | |")))
    ]
    return "\n".join(keep)


def replace_block(text: str, block: str) -> str:
    if BEGIN not in text or END not in text:
        raise SystemExit(f"README.md has no {BEGIN} ... {END} markers")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{block}\n{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", type=Path, default=ROOT / "results", help="the runner's results folder")
    p.add_argument("--readme", type=Path, default=ROOT / "README.md")
    p.add_argument("--check", action="store_true", help="do not write: exit 1 if the README's block differs")
    args = p.parse_args(argv)
    text = args.readme.read_text()
    new = replace_block(text, summary(args.results))
    if args.check:
        if new != text:
            print(
                f"{args.readme}: its results table is not the one {args.results}/*/table.csv give; run python scripts/readme_results.py"
            )
            return 1
        return 0
    if new != text:
        args.readme.write_text(new)
        print(f"wrote the results table of {args.readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
