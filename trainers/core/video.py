"""One closed-loop episode of a trained policy rendered to an .mp4 or .gif (the ``video`` extra: imageio, imageio-ffmpeg)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pico_gym.files import check_output_path
from trainers.core.closed_loop import make_env
from trainers.core.policy import TrainedPolicy

__all__ = ["record_video"]


def record_video(policy: TrainedPolicy, path: str | os.PathLike, seed: int = 0, max_steps: int | None = 1000, fps: int | None = None) -> Path:
    """Render one closed-loop episode headlessly (``rgb_array``, ``MUJOCO_GL=egl`` unless set) to ``path``.

    Frames are streamed to the file (no frame list in memory); ``max_steps`` caps the length. The path
    (``.mp4`` or ``.gif``, a writable folder) is checked before the episode starts.
    """
    try:
        import imageio.v2 as imageio
    except ImportError:
        raise RuntimeError("saving a video needs imageio: pip install 'pico_gym[video]' (imageio and imageio-ffmpeg)") from None
    path = check_output_path(path, (".mp4", ".gif"), overwrite=True, what="video", option="--video")
    os.environ.setdefault("MUJOCO_GL", "egl")
    tm = policy.trained
    path.parent.mkdir(parents=True, exist_ok=True)
    env = make_env(tm.env_id, tm.env_kwargs, stop_on_success=True, render_mode="rgb_array")
    try:
        fps = fps or int(env.metadata.get("render_fps", 25))
        try:
            writer = imageio.get_writer(path, fps=fps) if path.suffix != ".gif" else imageio.get_writer(path, duration=1.0 / fps)
        except (ValueError, RuntimeError, ImportError) as exc:
            raise RuntimeError(f"could not open {path} for writing ({exc}); for .mp4 install imageio-ffmpeg, or use a .gif path") from exc
        with writer:
            obs, _ = env.reset(seed=seed)
            state, start = None, np.ones(1, bool)
            writer.append_data(env.render())
            steps = 0
            while True:
                action, state = policy.predict(obs, state, start)
                start = np.zeros(1, bool)
                obs, _, terminated, truncated, _ = env.step(action)
                writer.append_data(env.render())
                steps += 1
                if terminated or truncated or (max_steps is not None and steps >= max_steps):
                    break
    finally:
        env.close()
    return path
