"""One closed-loop episode of a trained policy rendered to an .mp4 or .gif, with what it runs drawn beside the robot.

Every frame gets a panel on its right ([`overlay`][trainers.core.video.overlay]): the step, the primitive the
policy runs (PICO: the most likely one; TACO: its current sub-policy), one bar per
primitive with its weight ``lambda_k`` (PICO's blend weights: in blend mode the action
is ``sum_k lambda_k pi_k(s)``), and the label the env's scripted expert gives the same
observation (it shadows the policy: what the task needs there), marked on its bar.
Models that do not label steps (plain BC) get the expert's label only.
Needs the ``video`` extra (imageio, imageio-ffmpeg for .mp4; Pillow draws the panel).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import pico_gym
from pico_gym.files import check_output_path
from trainers.core.closed_loop import make_env
from trainers.core.policy import TrainedPolicy
from trainers.core.registry import get_method

__all__ = ["PANEL_WIDTH", "overlay", "record_video"]

#: width (pixels) of the panel drawn to the right of each frame
PANEL_WIDTH = 220

_HEADER = 94  # pixels above the first bar
_BG, _TEXT, _DIM = (24, 26, 32), (235, 235, 235), (150, 150, 160)
_BAR, _RUN, _EXPERT = (80, 130, 200), (245, 160, 40), (90, 200, 120)


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):  # a Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def overlay(
    frame: np.ndarray,
    names: Sequence[str],
    weights: np.ndarray | None,
    expert: str | None,
    step: int,
    title: str = "",
) -> np.ndarray:
    """``frame`` (H, W, 3 uint8) with a panel of width `PANEL_WIDTH` appended on the right.

    A frame too short for one 12-pixel bar per primitive is padded below.

    Args:
        names: the policy's primitive names (one bar each; none without ``weights``).
        weights: ``(K,)`` the primitives' weights this step (sum 1), or None (a model that labels no steps).
        expert: the name of the expert's label for this step, or None (no expert).
        step: the control step shown.
        title: the first line (the method and its mode).
    """
    from PIL import Image, ImageDraw

    frame = np.asarray(frame, dtype=np.uint8)
    rows = len(names) if weights is not None else 0
    h = max(frame.shape[0], _HEADER + 12 * rows + 4)  # a frame too short for the bars is padded below
    if h > frame.shape[0]:
        frame = np.concatenate([frame, np.full((h - frame.shape[0], *frame.shape[1:]), _BG, np.uint8)], axis=0)
    panel = Image.new("RGB", (PANEL_WIDTH, h), _BG)
    draw = ImageDraw.Draw(panel)
    small, big = _font(11), _font(13)
    y = 6
    draw.text((8, y), title, fill=_TEXT, font=big)
    y += 18
    draw.text((8, y), f"step {step}", fill=_DIM, font=small)
    y += 16
    running = None if weights is None else int(np.argmax(weights))
    draw.text((8, y), "runs:   " + (names[running] if running is not None else "-"), fill=_RUN, font=big)
    y += 17
    draw.text((8, y), "expert: " + (expert if expert is not None else "-"), fill=_EXPERT, font=big)
    y += 22
    if weights is not None and len(names):
        draw.text((8, y), "weights (lambda)", fill=_DIM, font=small)
        y = _HEADER
        row = max(8, min(20, (h - y - 4) // len(names)))
        bar_x = 72
        bar_w = PANEL_WIDTH - bar_x - 10
        for k, name in enumerate(names):
            top = y + k * row
            draw.text((8, top), name[:10], fill=_EXPERT if name == expert else _TEXT, font=small)
            draw.rectangle([bar_x, top + 2, bar_x + bar_w, top + row - 3], outline=(60, 62, 70))
            fill = int(round(float(np.clip(weights[k], 0.0, 1.0)) * bar_w))
            if fill:
                draw.rectangle([bar_x, top + 2, bar_x + fill, top + row - 3], fill=_RUN if k == running else _BAR)
            if name == expert:
                draw.rectangle([bar_x - 6, top + 3, bar_x - 3, top + row - 4], fill=_EXPERT)
    return np.concatenate([frame, np.asarray(panel, dtype=np.uint8)], axis=1)


def _title(policy: TrainedPolicy) -> str:
    label = get_method(policy.trained.method).display_name
    return f"{label} ({policy.mode})" if len(policy.model.policy_modes) > 1 else label


def record_video(
    policy: TrainedPolicy,
    path: str | os.PathLike,
    seed: int = 0,
    max_steps: int | None = 1000,
    fps: int | None = None,
    every: int = 1,
    size: tuple[int, int] | None = None,
) -> Path:
    """Render one closed-loop episode headlessly (``rgb_array``, ``MUJOCO_GL=egl`` unless set) to ``path``, panel included.

    Frames are streamed to the file (no frame list in memory); ``max_steps`` caps the length; ``every``
    keeps one control step in ``every`` (a GIF small enough for a web page); ``size`` = ``(width, height)``
    of the rendered robot image (default: the env's). The path (``.mp4`` or ``.gif``, a writable folder)
    is checked before the episode starts. The expert of the env shadows the policy for the panel's label.
    """
    try:
        import imageio.v2 as imageio
    except ImportError:
        raise RuntimeError(
            "saving a video needs imageio: pip install 'pico_gym[video]' (imageio and imageio-ffmpeg)"
        ) from None
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    path = check_output_path(path, (".mp4", ".gif"), overwrite=True, what="video", option="--video")
    os.environ.setdefault("MUJOCO_GL", "egl")
    tm = policy.trained
    path.parent.mkdir(parents=True, exist_ok=True)
    env_kwargs = dict(tm.env_kwargs or {})
    if size is not None:
        env_kwargs.update(width=int(size[0]), height=int(size[1]))
    env = make_env(tm.env_id, env_kwargs, stop_on_success=True, render_mode="rgb_array")
    try:
        expert = pico_gym.make_expert(env)
    except (TypeError, NotImplementedError):  # an env without a scripted expert: no expert label
        expert = None
    env_names = list(env.unwrapped.primitive_names)
    names, title = policy.primitive_names, _title(policy)
    try:
        fps = fps or max(1, round(int(env.metadata.get("render_fps", 25)) / every))
        try:
            writer = (
                imageio.get_writer(path, fps=fps)
                if path.suffix != ".gif"
                else imageio.get_writer(path, duration=1000.0 / fps, loop=0)
            )
        except (ValueError, RuntimeError, ImportError) as exc:
            raise RuntimeError(
                f"could not open {path} for writing ({exc}); for .mp4 install imageio-ffmpeg, or use a .gif path"
            ) from exc
        with writer:
            obs, _ = env.reset(seed=seed)
            state, start = None, np.ones(1, bool)
            steps = 0
            while True:
                label = env_names[expert.act(obs)[1]] if expert is not None else None
                policy.last_lambda = None
                action, state = policy.predict(obs, state, start)
                weights = None if policy.last_lambda is None else policy.last_lambda[0]
                if steps % every == 0:
                    writer.append_data(overlay(env.render(), names, weights, label, steps, title))
                start = np.zeros(1, bool)
                obs, _, terminated, truncated, _ = env.step(action)
                steps += 1
                if terminated or truncated or (max_steps is not None and steps >= max_steps):
                    writer.append_data(overlay(env.render(), names, weights, label, steps, title))
                    break
    finally:
        env.close()
    return path
