"""Shared MuJoCo machinery for the pico_gym goal environments.

Every task env subclasses [`PicoMujocoGoalEnv`][pico_gym.envs.base.PicoMujocoGoalEnv] and fills in a handful of
hooks (``_reset_sim``, ``_sample_goal``, ``_set_action``, ``_get_obs``,
``_get_info``, ``compute_reward``); stepping, action validation, divergence
detection, rendering, seeding and pickling live here once.

Observation vectors are described by an [`ObservationLayout`][pico_gym.envs.base.ObservationLayout]: the one
place where the name, size, units and meaning of every slice are written down.
Everything else (experts, trainers, docs) refers to those names.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import io
import math
import os
import sys
from collections.abc import Sequence
from importlib import resources
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from pico_gym.envs.task import GENERIC_TASK, TaskSpec

# gymnasium_robotics prints a notice about its Adroit envs to stderr on import; it does not concern us
with contextlib.redirect_stderr(io.StringIO()):
    from gymnasium_robotics.core import GoalEnv

__all__ = [
    "ObsField",
    "ObservationLayout",
    "PicoMujocoGoalEnv",
    "NoDisplayError",
    "ScriptedExpert",
    "SimulationDivergedError",
    "asset_path",
    "disturbance_setting",
    "joint_qpos_adr",
    "joint_qvel_adr",
]


class SimulationDivergedError(RuntimeError):
    """The physics produced non-finite or exploding state (MuJoCo bad QACC)."""


class NoDisplayError(RuntimeError):
    """``render_mode="human"`` was asked for where there is no display to open a window on."""


def _check_display() -> None:
    """Raise [`NoDisplayError`][pico_gym.envs.base.NoDisplayError] on an X11/Wayland system without a display (before GLFW is touched:
    GLFW aborts the whole process there, with a C assertion no Python code can catch)."""
    if (
        os.name == "posix"
        and sys.platform != "darwin"
        and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    ):
        raise NoDisplayError(
            "render_mode='human' opens a window, but neither DISPLAY nor WAYLAND_DISPLAY is set (no display); "
            "render offscreen instead with render_mode='rgb_array' (headless: MUJOCO_GL=egl, or MUJOCO_GL=osmesa without a GPU), "
            "or run under a display (e.g. xvfb-run)"
        )


def asset_path(filename: str) -> str:
    """Absolute path of an MJCF file shipped in ``pico_gym/assets``."""
    path = resources.files("pico_gym") / "assets" / filename
    if not path.is_file():
        raise FileNotFoundError(f"pico_gym asset {filename!r} not found at {path}")
    return str(path)


# --- small joint helpers (gymnasium_robotics.mujoco_utils' versions break on mujoco>=3.12) ---


def _joint_id(model: mujoco.MjModel, name: str) -> int:
    jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
    if jid < 0:
        raise KeyError(f"no joint named {name!r} in the model")
    return jid


_JOINT_QPOS_SIZE = {
    int(mujoco.mjtJoint.mjJNT_FREE): 7,
    int(mujoco.mjtJoint.mjJNT_BALL): 4,
    int(mujoco.mjtJoint.mjJNT_SLIDE): 1,
    int(mujoco.mjtJoint.mjJNT_HINGE): 1,
}
_JOINT_QVEL_SIZE = {
    int(mujoco.mjtJoint.mjJNT_FREE): 6,
    int(mujoco.mjtJoint.mjJNT_BALL): 3,
    int(mujoco.mjtJoint.mjJNT_SLIDE): 1,
    int(mujoco.mjtJoint.mjJNT_HINGE): 1,
}


def joint_qpos_adr(model: mujoco.MjModel, name: str) -> slice:
    """Slice of ``data.qpos`` that holds joint ``name`` (works for every joint type)."""
    jid = _joint_id(model, name)
    adr = int(model.jnt_qposadr[jid])
    return slice(adr, adr + _JOINT_QPOS_SIZE[int(model.jnt_type[jid])])


def joint_qvel_adr(model: mujoco.MjModel, name: str) -> slice:
    """Slice of ``data.qvel`` that holds joint ``name`` (works for every joint type)."""
    jid = _joint_id(model, name)
    adr = int(model.jnt_dofadr[jid])
    return slice(adr, adr + _JOINT_QVEL_SIZE[int(model.jnt_type[jid])])


# --- observation layout ---


@dataclasses.dataclass(frozen=True)
class ObsField:
    """One named slice of an observation vector."""

    name: str
    size: int
    unit: str
    description: str


class ObservationLayout:
    """Ordered, named slices of a flat observation vector.

    >>> layout = ObservationLayout([ObsField("q", 6, "rad", "joint angles")])
    >>> layout["q"]
    slice(0, 6, None)
    """

    def __init__(self, fields: Sequence[ObsField]):
        self.fields: tuple[ObsField, ...] = tuple(fields)
        self._slices: dict[str, slice] = {}
        start = 0
        for f in self.fields:
            if f.name in self._slices:
                raise ValueError(f"duplicate observation field {f.name!r}")
            self._slices[f.name] = slice(start, start + f.size)
            start += f.size
        self.size = start

    def __getitem__(self, name: str) -> slice:
        try:
            return self._slices[name]
        except KeyError:
            raise KeyError(f"unknown observation field {name!r}; fields are {list(self._slices)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self._slices

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.fields]

    def concatenate(self, parts: dict[str, np.ndarray]) -> np.ndarray:
        """Build the flat vector from ``{field name: values}``, checking every size."""
        missing = set(self._slices) - set(parts)
        if missing:
            raise KeyError(f"observation fields not provided: {sorted(missing)}")
        out = np.empty(self.size, dtype=np.float64)
        for f in self.fields:
            v = np.asarray(parts[f.name], dtype=np.float64).ravel()
            if v.size != f.size:
                raise ValueError(f"observation field {f.name!r} has {v.size} values, expected {f.size}")
            out[self._slices[f.name]] = v
        return out

    def markdown_table(self) -> str:
        """The layout as a Markdown table (name, indices, units, meaning)."""
        rows = ["| name | indices | unit | description |", "|---|---|---|---|"]
        for f in self.fields:
            s = self._slices[f.name]
            rows.append(f"| `{f.name}` | {s.start}:{s.stop} | {f.unit} | {f.description} |")
        return "\n".join(rows)


# --- the environment base ---


def disturbance_setting(disturbance: str | None) -> dict[str, Any]:
    """The env options of a closed-loop setting said in full: undisturbed, or ``disturbance`` in every episode.

    Passed as ``env_kwargs`` they override whatever a model's demos were collected under (a disturbance, or a
    share of disturbed episodes), so the same model can be measured in each setting.
    """
    return (
        {"disturbance": None} if disturbance is None else {"disturbance": disturbance, "disturbance_probability": 1.0}
    )


class PicoMujocoGoalEnv(GoalEnv):
    """Base class: a MuJoCo scene stepped ``n_substeps`` physics steps per action.

    Subclasses set the class attributes ``model_file``, ``n_substeps``,
    ``primitive_names``, ``obs_layout``, ``goal_size`` and ``action_size`` and
    implement the hooks; an env that offers ``disturbances`` implements ``_plan_disturbance`` and
    ``_disturb`` too. Actions are validated (shape, finiteness) before they
    reach the simulator and saturate at ``[-1, 1]`` (actuator ``ctrlrange``); a diverged simulation raises
    [`SimulationDivergedError`][pico_gym.envs.base.SimulationDivergedError] instead of returning NaNs.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 25}
    reset_options: ClassVar[tuple[str, ...]] = ()
    """the keys ``reset(options=...)`` understands (none by default); any other key is a ``ValueError``"""
    disturbances: ClassVar[tuple[str, ...]] = ()
    """the values the constructor's ``disturbance`` argument takes besides ``None`` (each env's docstring says
    what they do); any other value is a ``ValueError``"""

    task_spec: ClassVar[TaskSpec] = GENERIC_TASK
    """the task's facts for collection and training (feature sets, DART defaults, policy mode, training defaults),
    read through [`pico_gym.task_spec`][pico_gym.task_spec]"""

    model_file: ClassVar[str]
    """the MJCF: a file name in ``pico_gym/assets``, or an absolute path (an env defined outside the package)"""
    n_substeps: ClassVar[int]
    primitive_names: ClassVar[tuple[str, ...]]
    obs_layout: ClassVar[ObservationLayout]
    goal_size: ClassVar[int]
    action_size: ClassVar[int]
    expert_entry_point: ClassVar[str]
    """``"module:Class"`` of the scripted expert (resolved on use, so the env never imports its expert)"""
    default_camera_config: ClassVar[dict[str, Any]] = {}
    # state magnitude above which the simulation is considered diverged
    _divergence_limit: ClassVar[float] = 1e6
    _divergence_limit2: ClassVar[float] = _divergence_limit**2

    def __init__(
        self,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
        disturbance: str | None = None,
        disturbance_probability: float = 1.0,
    ):
        if disturbance is not None and disturbance not in self.disturbances:
            raise ValueError(
                f"{type(self).__name__}: disturbance must be None or one of {list(self.disturbances)}, got {disturbance!r}"
            )
        if (
            isinstance(disturbance_probability, bool)
            or not isinstance(disturbance_probability, (int, float))
            or not 0.0 <= disturbance_probability <= 1.0
        ):
            raise ValueError(
                f"{type(self).__name__}: disturbance_probability must be a number in [0, 1], got {disturbance_probability!r}"
            )
        self.disturbance = disturbance
        self.disturbance_probability = float(disturbance_probability)
        self.disturbed = False  # the episode's disturbance has happened (always False without one)
        self._disturb_episode = False  # this episode is one of the disturbed ones (drawn at reset)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if render_mode == "human":
            _check_display()
        self.model = mujoco.MjModel.from_xml_path(
            self.model_file if os.path.isabs(self.model_file) else asset_path(self.model_file)
        )
        self.data = mujoco.MjData(self.model)
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.dt))}
        self.episode_count = 0  # incremented by every reset; experts use it to notice new episodes
        self._renderer = None
        self._setup()
        self._bind_views()

        self._action_shape = (self.action_size,)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.action_size,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(-np.inf, np.inf, shape=(self.obs_layout.size,), dtype=np.float64),
                "achieved_goal": spaces.Box(-np.inf, np.inf, shape=(self.goal_size,), dtype=np.float64),
                "desired_goal": spaces.Box(-np.inf, np.inf, shape=(self.goal_size,), dtype=np.float64),
            }
        )

    # ---- hooks for subclasses ----
    def _setup(self) -> None:
        """Cache ids and addresses after the model is loaded (optional)."""

    def _bind_views(self) -> None:
        """(Re)bind numpy views into ``self.data`` read every step.

        Called after ``_setup`` and again after unpickling (a view of the old
        ``MjData`` would point into a copy). Subclasses extend it with ``super()``.
        """
        self._v_warning_counts = self.data.warning.number
        self._v_qpos, self._v_qvel = self.data.qpos, self.data.qvel

    def _reset_sim(self) -> None:
        """Randomize the initial state using ``self.np_random`` (data already reset)."""
        raise NotImplementedError

    def _sample_goal(self) -> np.ndarray:
        raise NotImplementedError

    def _set_action(self, action: np.ndarray) -> None:
        """Write a validated action in ``[-1, 1]`` to ``self.data.ctrl``."""
        raise NotImplementedError

    def _after_substeps(self) -> None:
        """Update task state after the physics steps of one control step (optional)."""

    # Disturbances (the constructor's ``disturbance``, one of ``disturbances``): once per episode (each episode
    # with probability ``disturbance_probability``, default 1) the env perturbs its own state. Both hooks run only
    # when a disturbance is set, so without one nothing is drawn from ``self.np_random`` and the env is exactly
    # the undisturbed one; with probability 1 no coin is drawn (the draws are those of the setting without it).
    def _plan_disturbance(self) -> None:
        """Draw this episode's disturbance (when, how much) from ``self.np_random``; called by ``reset`` after
        ``_sample_goal``, so the initial state and goal are those of the undisturbed env."""
        raise NotImplementedError

    def _disturb(self) -> bool:
        """Called after ``_after_substeps`` at every step until the disturbance has happened: apply it if its
        moment has come and return True then (the step's observation and ``info`` already show it)."""
        raise NotImplementedError

    def _get_obs(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def _get_info(self) -> dict[str, Any]:
        """Must contain ``is_success``."""
        raise NotImplementedError

    def compute_terminated(self, achieved_goal, desired_goal, info) -> bool:
        return False

    def compute_truncated(self, achieved_goal, desired_goal, info) -> bool:
        return False  # the TimeLimit wrapper truncates

    # ---- Gymnasium API ----
    @property
    def dt(self) -> float:
        """Control period in seconds (physics timestep x ``n_substeps``)."""
        return float(self.model.opt.timestep) * self.n_substeps

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        unknown = sorted(set(options or {}) - set(self.reset_options))
        if unknown:
            raise ValueError(
                f"{type(self).__name__}.reset: unknown option(s) {unknown}; "
                + (
                    f"known options are {list(self.reset_options)}"
                    if self.reset_options
                    else "this env takes no reset options"
                )
            )
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        self._reset_sim()
        mujoco.mj_forward(self.model, self.data)
        self.goal = np.asarray(self._sample_goal(), dtype=np.float64)
        if self.disturbance is not None:
            self.disturbed = False
            p = self.disturbance_probability
            self._disturb_episode = p >= 1.0 or bool(self.np_random.random() < p)
            self._plan_disturbance()
        self.episode_count += 1
        obs = self._get_obs()
        info = self._get_info()
        if self.disturbance is not None:
            info["disturbed"] = self.disturbed
        if self.render_mode == "human":
            self.render()
        return obs, info

    def validate_action(self, action) -> np.ndarray:
        """Check an action's shape and finiteness; return it as a float64 array (not clipped).

        Saturation to ``[-1, 1]`` is the actuators' job: every env maps the
        action linearly onto actuator controls whose MJCF ``ctrlrange`` is the
        image of ``[-1, 1]``, and MuJoCo clamps controls to ``ctrlrange``. So an
        out-of-range action acts exactly like the clipped one (tested), without
        a per-step clip in Python.
        """
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self._action_shape:
            raise ValueError(f"{type(self).__name__}: action must have shape ({self.action_size},), got {a.shape}")
        # a @ a is non-finite when an entry is (or when huge entries overflow: then look closer)
        if not math.isfinite(a @ a) and not np.isfinite(a).all():
            raise ValueError(f"{type(self).__name__}: action contains NaN or inf: {a}")
        return a

    def step(self, action):
        self._set_action(self.validate_action(action))
        warnings_before = self._instability_warnings()
        mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)
        self._check_diverged(warnings_before)
        self._after_substeps()
        if self.disturbance is not None and self._disturb_episode and not self.disturbed:
            self.disturbed = self._disturb()
        obs = self._get_obs()
        info = self._get_info()
        if self.disturbance is not None:
            info["disturbed"] = self.disturbed  # True from the step the disturbance happened on
        achieved = obs["achieved_goal"]
        reward = float(self.compute_reward(achieved, self.goal, info))
        terminated = bool(self.compute_terminated(achieved, self.goal, info))
        truncated = bool(self.compute_truncated(achieved, self.goal, info))
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    _BADQPOS = int(mujoco.mjtWarning.mjWARN_BADQPOS)
    _BADQVEL = int(mujoco.mjtWarning.mjWARN_BADQVEL)
    _BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)

    def _instability_warnings(self) -> int:
        w = self._v_warning_counts
        return int(w[self._BADQPOS] + w[self._BADQVEL] + w[self._BADQACC])

    def _check_diverged(self, warnings_before: int) -> None:
        # MuJoCo resets the state itself when it detects bad qpos/qvel/qacc, so count its warnings too
        unstable = self._instability_warnings() > warnings_before
        qpos, qvel = self._v_qpos, self._v_qvel
        # |state|^2 below the limit; False for NaN and inf too, so one comparison checks finiteness
        if unstable or not (float(qpos @ qpos) + float(qvel @ qvel) < self._divergence_limit2):
            state = np.concatenate([qpos, qvel])
            raise SimulationDivergedError(
                f"{type(self).__name__}: the simulation diverged at t={self.data.time:.3f}s "
                f"(MuJoCo instability warning: {unstable}, max |state| = {np.nanmax(np.abs(state)):.3g}); "
                "reset the environment"
            )

    # ---- rendering ----
    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to gym.make")
            return None
        if self._renderer is None:
            if self.render_mode == "human":
                _check_display()
            from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

            self._renderer = MujocoRenderer(
                self.model,
                self.data,
                default_cam_config=self.default_camera_config or None,
                width=self.width,
                height=self.height,
            )
        return self._renderer.render(self.render_mode)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ---- pickling: MjModel/MjData pickle natively; the renderer does not ----
    def __getstate__(self):
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._bind_views()

    # ---- conveniences for experts and tests ----
    def make_expert(self) -> ScriptedExpert:
        """The scripted expert that solves this task: the class named by ``expert_entry_point``."""
        module, _, name = self.expert_entry_point.partition(":")
        return getattr(importlib.import_module(module), name)(self)

    @classmethod
    def task_sketch(cls, observation: dict[str, np.ndarray]) -> np.ndarray:
        """The episode's task sketch read from a (batched) observation: ``(..., L)`` int64 primitive labels in order.

        The weak supervision of sketch-based methods (TACO, CTC) and the plan a TACO policy follows.
        """
        raise NotImplementedError

    def body_pos(self, name: str) -> np.ndarray:
        return self.data.body(name).xpos.copy()

    def site_pos(self, name: str) -> np.ndarray:
        return self.data.site(name).xpos.copy()


class ScriptedExpert:
    """Base class of the scripted experts.

    ``act(obs)`` takes the (unbatched) Dict observation of the env it was made
    for and returns ``(action, primitive)``: a float32 action in ``[-1, 1]`` and
    the int label of the behavior primitive the step belongs to (an index into
    ``primitive_names``). The expert notices a new episode by itself (the env
    counts resets), so the same expert can be reused across episodes.
    """

    def __init__(self, env: gym.Env):
        self.env: PicoMujocoGoalEnv = env.unwrapped  # type: ignore[assignment]
        if not isinstance(self.env, PicoMujocoGoalEnv):
            raise TypeError(f"{type(self).__name__} needs a pico_gym env, got {type(env.unwrapped).__name__}")
        self.primitive_names = self.env.primitive_names
        self._episode_seen = -1

    def reset(self) -> None:
        """Forget the per-episode state (called automatically on a new episode)."""

    def act(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, int]:
        if self.env.episode_count != self._episode_seen:
            self._episode_seen = self.env.episode_count
            self.reset()
        action, primitive = self._act(obs)
        return np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0), int(primitive)

    def _act(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, int]:
        raise NotImplementedError
