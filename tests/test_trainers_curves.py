"""Learning curves: ``--tensorboard DIR`` writes every number of metrics.jsonl as TensorBoard scalars, and
``pico-train plot`` draws one or more runs' curves to a PNG."""

from __future__ import annotations

import json

import numpy as np
import pytest
from synthetic import two_primitive_dataset

from pico_gym import datasets
from trainers.cli import main


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("curves") / "syn.npz"
    datasets.save(two_primitive_dataset(episodes=12, seed=0), path)
    return path


def test_tensorboard_gets_every_training_curve(data, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    runs, tb = tmp_path / "runs", tmp_path / "tb"
    assert (
        main(
            [
                "fit",
                str(data),
                "--method",
                "bc",
                "--epochs",
                "3",
                "--name",
                "bc",
                "--run-dir",
                str(runs),
                "--no-progress",
                "--tensorboard",
                str(tb),
            ]
        )
        == 0
    )
    records = [json.loads(line) for line in (runs / "bc" / "metrics.jsonl").read_text().splitlines()]
    acc = EventAccumulator(str(tb / "bc"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    numbers = {k for r in records for k, v in r.items() if k != "epoch" and isinstance(v, (int, float))}
    assert tags == numbers and "val_mse" in tags and "train_loss" in tags
    assert [(e.step, round(e.value, 5)) for e in acc.Scalars("val_mse")] == [
        (r["epoch"], round(r["val_mse"], 5)) for r in records
    ]


def test_without_the_option_no_tensorboard_folder(data, tmp_path):
    assert (
        main(
            [
                "fit",
                str(data),
                "--method",
                "bc",
                "--epochs",
                "1",
                "--name",
                "bc",
                "--run-dir",
                str(tmp_path / "runs"),
                "--no-progress",
            ]
        )
        == 0
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs"]


def test_plot_draws_the_curves_of_several_runs(data, tmp_path, capsys):
    runs = tmp_path / "runs"
    for name, lr in (("a", "1e-3"), ("b", "3e-3")):
        assert (
            main(
                [
                    "fit",
                    str(data),
                    "--method",
                    "bc",
                    "--epochs",
                    "2",
                    "--lr",
                    lr,
                    "--name",
                    name,
                    "--run-dir",
                    str(runs),
                    "--no-progress",
                ]
            )
            == 0
        )
    png = tmp_path / "curves.png"
    assert main(["plot", str(runs / "a"), str(runs / "b"), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and "2 run(s)" in capsys.readouterr().out
    assert main(["plot", str(runs / "a"), "--out", str(png), "--metrics", "no_such_metric"]) == 2
    assert "no_such_metric" in capsys.readouterr().err
    assert main(["plot", str(tmp_path), "--out", str(png)]) == 2
    assert "no metrics.jsonl" in capsys.readouterr().err


def test_the_video_panel_shows_the_weights_the_running_primitive_and_the_expert():
    from trainers.core import video

    frame = np.zeros((160, 160, 3), np.uint8)
    out = video.overlay(frame, ["reach", "grasp", "lift"], np.array([0.1, 0.7, 0.2]), "lift", 12, "PICO (blend)")
    assert out.shape == (160, 160 + video.PANEL_WIDTH, 3) and np.array_equal(out[:, :160], frame)
    tall = video.overlay(np.zeros((60, 80, 3), np.uint8), [f"p{k}" for k in range(10)], np.full(10, 0.1), None, 0)
    assert tall.shape[0] >= 94 + 10 * 12  # a short frame is padded so that every primitive gets its bar
    panel = out[:, 160:]
    running = np.all(panel == video._RUN, axis=-1)
    bars = np.all(panel == video._BAR, axis=-1)
    # the running primitive's bar (grasp, 70%) is the widest in its colour; the others are drawn in the bar colour
    assert running.sum(1).max() > 0.6 * (video.PANEL_WIDTH - 82) and bars.any()
    assert np.all(panel == video._EXPERT, axis=-1).any()  # the expert's marker
    none = video.overlay(frame[:120], ["reach"], None, None, 0, "BC")
    assert none.shape[0] == 120
    assert np.all(none[:, 160:] == video._RUN, axis=-1).sum(1).max() < 20  # no bars without weights (only text)
