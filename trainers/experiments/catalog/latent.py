"""``latent``: the paper's Figure 5, the metacontroller's hidden states projected to 2-D."""

from __future__ import annotations

from pathlib import Path

from trainers.experiments import figures
from trainers.experiments.catalog.base import HUSKY, Context, Experiment, Table
from trainers.experiments.store import Job


def _latent_jobs(c: Context) -> dict[str, Job]:
    s = c.profile.seeds[0]
    fit = c.husky_frozen(s)
    return {
        "latent": Job.make(
            "latent",
            f"husky__latent__s{s}",
            {"data": c.data[HUSKY].path, "data_sha256": c.data[HUSKY].sha256, "seed": s},
            fit=fit,
        )
    }


def _latent_report(c: Context, results, out: Path):
    r = results.get("latent")
    rows = (
        []
        if r is None
        else [
            {
                "projection": "PCA",
                "explained variance (2 components)": f"{100 * sum(r['explained']):.1f}%",
                "points": len(r["labels"]),
            }
        ]
    )
    table = Table(
        "Figure 5: the metacontroller's states over the Husky test demos, projected to 2-D",
        ["projection", "explained variance (2 components)", "points"],
        rows,
        ["Coloured by ground-truth primitive; t-SNE as well when scikit-learn is installed."],
    )
    return [table], [f for f in [figures.latent(r, out / "latent.png")] if f]


#: this module's experiments (``pico-train experiment NAME``)
EXPERIMENTS = (
    Experiment(
        "latent",
        "Figure 5: the metacontroller's hidden states, projected to 2-D",
        _latent_jobs,
        _latent_report,
        (HUSKY,),
    ),
)
