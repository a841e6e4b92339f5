"""Kinova Jaco dial pad: press a 4-digit sequence on a shuffled 10-key pad (TACO's "dial" domain)."""

from __future__ import annotations

from typing import Any, ClassVar

import mujoco
import numpy as np

from pico_gym.envs.base import ObservationLayout, ObsField, PicoMujocoGoalEnv, joint_qpos_adr, joint_qvel_adr
from pico_gym.envs.jaco_dial_task import DIAL_TASK
from pico_gym.envs.task import TaskSpec

__all__ = ["JacoDialEnv", "ARM_JOINTS", "FINGER_JOINTS", "HOME_QPOS", "SEQUENCE_LENGTH", "N_KEYS"]

N_KEYS = 10
SEQUENCE_LENGTH = 4
ARM_JOINTS = tuple(f"joint_{i}" for i in range(1, 7))
FINGER_JOINTS = tuple(f"finger_joint_{i}" for i in range(1, 4))
# Home pose (rad): fingertip about 0.25 m above the pad, hand pointing down; fingers half closed (pointing).
HOME_QPOS = np.array([-0.127, 1.136, -0.165, 0.455, 1.594, -1.742, 0.4, 0.4, 0.4])
START_JITTER = 0.1  # rad, uniform per joint around HOME_QPOS
PRESS_DEPTH = 0.012  # m of key depression that registers a press (travel is 0.018 m)
REARM_DEPTH = 0.003  # m: a pressed key re-arms once it springs back above this depression
# Disturbances (see JacoDialEnv's docstring)
IMPULSE_STEPS = (10, 100)  # the impulse comes at a step uniform in this range (inclusive, steps after reset)
IMPULSE_SPEED = 1.0  # rad/s: each arm joint's velocity jumps by a uniform draw in [-IMPULSE_SPEED, IMPULSE_SPEED]
RESHUFFLE_DELAY = (0, 30)  # the reshuffle comes this many steps (uniform, inclusive) after the first registered press
# One colour per digit (rendering only), index = digit.
DIGIT_COLORS = np.array(
    [
        [0.90, 0.30, 0.25, 1.0],
        [0.95, 0.60, 0.20, 1.0],
        [0.95, 0.85, 0.25, 1.0],
        [0.55, 0.80, 0.30, 1.0],
        [0.25, 0.70, 0.45, 1.0],
        [0.25, 0.75, 0.80, 1.0],
        [0.30, 0.50, 0.90, 1.0],
        [0.55, 0.40, 0.85, 1.0],
        [0.85, 0.45, 0.75, 1.0],
        [0.85, 0.85, 0.85, 1.0],
    ]
)
# Seven-segment glyphs (segments a..g) drawn on each key top, index = digit.
_SEGMENTS = "abcdefg"
_GLYPHS = ("abcdef", "bc", "abdeg", "abcdg", "bcfg", "acdfg", "acdefg", "abc", "abcdefg", "abcdfg")
_GLYPH_MASK = np.array([[s in g for s in _SEGMENTS] for g in _GLYPHS], dtype=bool)  # (10 digits, 7)


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """``idx`` as a slice when it is a contiguous ascending run, else unchanged."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class JacoDialEnv(PicoMujocoGoalEnv):
    """Kinova Jaco arm pressing a 4-digit sequence on a 10-key dial pad with shuffled digits.

    ## Description

    A re-implementation of the "dial" domain of TACO (Shiarli et al., 2018), as used by
    PICO. A Kinova Jaco 2 arm (6 revolute arm joints + 3 finger joints, all driven by
    joint velocity servos) stands on a table in front of a dial pad of 10 square keys: a 3x3 grid
    plus one key below the middle column (key slots 0-8 row by row from the far row,
    slot 9 nearest to the robot), 0.14 m between key centres, keys 0.11 m wide (a
    0.03 m gap so that the fingers cannot press two keys at once), pad centre 0.5 m in
    front of the arm base, key tops 0.06 m above the table. Every episode assigns the
    digits 0-9 to the slots by a random permutation (``key_slots[digit] = slot``; keys
    are coloured and carry a seven-segment glyph of their digit when rendered) and
    draws a task of 4 digits (``task``, a tuple), no digit twice in a row, each next
    digit uniform among the other 9. ``slot_digits`` is the inverse permutation
    (slot -> digit); ``pressed`` lists the task digits pressed so far.

    Every key is a body on a vertical slide joint with a spring (400 N/m, damping
    4 N s/m, travel 0.018 m). A press is registered when the key's depression exceeds
    ``PRESS_DEPTH`` = 0.012 m at the end of a control step; the key re-arms once it has
    sprung back above ``REARM_DEPTH`` = 0.003 m. Only the fingers and the palm collide
    with the keys (no other contacts are simulated).

    Arm kinematics: classic Denavit-Hartenberg parameters of the Jaco 2 6-DoF
    "non-spherical" (curved) wrist, with Kinova's link lengths D1 0.2755, D2 0.41,
    D3 0.2073, D4 0.0741, D5 0.0741, D6 0.16, e2 0.0098 m and wrist angle
    ``aa = 30 deg``, i.e. 2 aa = 60 deg between consecutive wrist axes (4-5 and 5-6).
    With ``k = sin(aa) / sin(2 aa)``, d4b = D3 + k D4, d5b = k (D4 + D5),
    d6b = k D5 + D6; rows (alpha, a, d): (pi/2, 0, D1), (pi, D2, 0), (pi/2, 0, -e2),
    (pi/3, 0, -d4b), (pi/3, 0, -d5b), (pi, 0, -d6b). The joint angles of this env are
    the DH thetas themselves (Kinova's own joint zero offsets are not applied); the
    hand frame's z axis is the approach direction. The arm joints are unlimited
    (continuous), the fingers are limited to [-0.2, 1.1] rad; all joints carry a
    little passive damping (0.5 N m s/rad for joints 1-3, 0.1 for 4-6, 0.01 for the
    fingers) and rotor armature, like the Jaco's geared actuators. The fingertip site used for
    pressing lies on that axis 0.085 m beyond the finger roots, where the three
    fingertips meet in the pointing configuration (finger angle about 0.4 rad).

    ## Action Space

    ``Box(-1, 1, (9,), float32)``: normalized joint VELOCITY TARGETS. Action ``a_i``
    asks joint ``i`` to turn at ``a_i x max_joint_speed[i]`` rad/s, where
    ``max_joint_speed`` is the upper ``ctrlrange`` of the MJCF's velocity servos
    (single source of truth): 0.5 rad/s for every arm joint and every finger. Each
    servo applies ``kv (target - qvel)`` (kv 40 N m s/rad for joints 1-3, 5 for 4-6,
    0.5 for the fingers; about 20-25 ms time constant), clamped to +-30 N m (joints
    1-3), +-8 N m (4-6), +-1 N m (fingers). Gravity is compensated (``gravcomp``), so
    a zero action holds the arm still (up to contact forces and the force limits).

    | index | actuator | joint | unit |
    |---|---|---|---|
    | 0-5 | `servo_1` ... `servo_6` | `joint_1` ... `joint_6` (base to wrist) | joint speed / 0.5 rad/s |
    | 6-8 | `finger_servo_1` ... `finger_servo_3` | `finger_joint_1` ... `finger_joint_3` (+ closes) | joint speed / 0.5 rad/s |

    ## Observation Space

    A Dict with ``observation`` (48,), ``desired_goal`` (40,) and ``achieved_goal`` (40,).
    ``observation[:39]`` is exactly the 39-D state of the original dataset.

    | name | indices | unit | description |
    |---|---|---|---|
    | `joint_pos` | 0:9 | rad | angles of joint_1..joint_6 then finger_joint_1..finger_joint_3 |
    | `key_vectors` | 9:39 | m | for digit k = 0..9 (digit order, not slot order) the world-frame vector from the fingertip site to the top centre of digit k's key, at 9+3k : 12+3k |
    | `joint_vel` | 39:48 | rad/s | velocities of the same 9 joints |

    ``desired_goal`` encodes the task: 4 one-hot blocks of 10, block i (indices
    10i:10i+10) is the one-hot of task digit i. ``achieved_goal`` is the progress in the
    same layout: block i is the one-hot of the digit pressed as step i of the
    sequence, zeros for steps not yet done.

    ## Rewards

    Sparse: 0 when the achieved goal equals the desired goal (all 4 digits pressed in
    order), -1 otherwise; ``compute_reward`` works on batches ``(N, 40)``.

    ## Starting State

    Every joint at ``HOME_QPOS`` plus uniform noise in [-0.1, 0.1] rad, zero velocity,
    keys at rest; a fresh digit permutation and task (all from ``self.np_random``).

    ## Episode End

    Terminated on success (the 4 digits pressed in order) and on a wrong press: any
    registered press of a digit other than the next one of the task ends the episode
    as a failure with ``info["wrong_press"] = True``. Truncated by the TimeLimit
    wrapper after 800 steps (32 s; expert demos under the default held DART noise take up to ~600) when made with ``gym.make``.

    ``info``: ``is_success`` (bool), ``progress`` (0-4 digits done), ``key_pressed``
    (digit whose press registered this step, or -1), ``wrong_press`` (bool); with a
    disturbance also ``disturbed`` (see Disturbances).

    ## Arguments

    ``gym.make("pico_gym/JacoDial-v0", render_mode=None, width=480, height=360)``
    (``render_mode="human"`` needs a display, else ``NoDisplayError``: use ``"rgb_array"`` with
    ``MUJOCO_GL=egl`` headless; ``reset(options=...)`` takes no options, an unknown key is a ``ValueError``).
    Control period 40 ms = 20 physics steps of 2 ms; the observation's key vectors are
    computed from the kinematics of the observed joint angles (refreshed after the
    physics steps). ``disturbance``: ``None`` (default: no disturbance), ``"impulse"`` or
    ``"reshuffle"``, see Disturbances; any other value is a ``ValueError`` naming these.
    ``disturbance_probability`` in [0, 1] (default 1: every episode): each episode is disturbed with this
    probability, drawn from ``self.np_random`` at ``reset`` (only when below 1).

    ## Disturbances

    ``gym.make("pico_gym/JacoDial-v0", disturbance="impulse")`` perturbs every episode once,
    to test closed-loop recovery. What and when is drawn from ``self.np_random`` at ``reset``,
    after the permutation, start pose and task (which are the undisturbed env's for the same
    seed; without a disturbance nothing is drawn, so the undisturbed env is unchanged).
    ``info["disturbed"]`` (only with a disturbance) is False until the step the disturbance
    happens on, True from it on; the observation of that step already shows it (the
    disturbance is applied after the step's physics and press detection).

    * ``"impulse"``: at step ``t`` after the reset, uniform in ``IMPULSE_STEPS`` = [10, 100]
      (0.4 to 4 s; the expert's episodes take 118 steps or more), the velocity of each of the
      6 arm joints jumps by a uniform draw in +-``IMPULSE_SPEED`` = 1 rad/s (a kick the velocity
      servos damp out within about 0.1 s; under unchanged actions it moves the fingertip 0.5 to
      4 cm off its path). A kick that throws the fingertip onto another key is a wrong press
      like any other. It does not happen if the episode ends first.
    * ``"reshuffle"``: at the first step that is at least ``n`` steps after the step of the
      first registered press (``n`` uniform in ``RESHUFFLE_DELAY`` = [0, 30], up to 1.2 s) and
      at which no key is pressed in deeper than ``REARM_DEPTH`` (so no key is held down
      across the change), the digits are dealt to the key slots again by a fresh uniform
      permutation (the reset's mechanism: ``key_slots``, ``slot_digits`` and the keys' paint
      change; the keys themselves stay where they are). The task and the progress are kept
      (``pressed``, ``achieved_goal``): the remaining digits are to be pressed at their new
      places; the observation's key vectors follow the new layout at once. It does not happen
      if the episode ends first.

    ## Version History

    * v0: initial version (actions changed from normalized torques to normalized
      joint velocity targets during development, before any release).
    """  # noqa: E501 (the observation table's rows are one line each)

    task_spec: ClassVar[TaskSpec] = DIAL_TASK
    model_file: ClassVar[str] = "jaco_dial.xml"
    n_substeps: ClassVar[int] = 20
    expert_entry_point: ClassVar[str] = "pico_gym.envs.jaco_dial_expert:JacoDialExpert"
    primitive_names: ClassVar[tuple[str, ...]] = tuple(f"press_{k}" for k in range(N_KEYS))
    goal_size: ClassVar[int] = N_KEYS * SEQUENCE_LENGTH
    action_size: ClassVar[int] = 9
    obs_layout: ClassVar[ObservationLayout] = ObservationLayout(
        [
            ObsField("joint_pos", 9, "rad", "joint_1..joint_6 then finger_joint_1..3 angles"),
            ObsField(
                "key_vectors", 3 * N_KEYS, "m", "fingertip -> top centre of digit k's key, k = 0..9 (digit order)"
            ),
            ObsField("joint_vel", 9, "rad/s", "velocities of the same 9 joints"),
        ]
    )
    default_camera_config: ClassVar[dict[str, Any]] = {
        "distance": 1.6,
        "azimuth": 130.0,
        "elevation": -30.0,
        "lookat": np.array([0.38, 0.0, 0.18]),
    }

    disturbances: ClassVar[tuple[str, ...]] = ("impulse", "reshuffle")

    def __init__(
        self,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
        disturbance: str | None = None,
        disturbance_probability: float = 1.0,
    ):
        super().__init__(
            render_mode=render_mode,
            width=width,
            height=height,
            disturbance=disturbance,
            disturbance_probability=disturbance_probability,
        )

    # ---- setup: every id and address is looked up once here ----
    def _setup(self) -> None:
        m = self.model
        joints = ARM_JOINTS + FINGER_JOINTS
        self._qpos_idx = np.array([joint_qpos_adr(m, j).start for j in joints])
        self._qvel_idx = np.array([joint_qvel_adr(m, j).start for j in joints])
        self._key_qpos_idx = np.array([joint_qpos_adr(m, f"key_joint_{s}").start for s in range(N_KEYS)])
        self._arm_dofs = np.array([joint_qvel_adr(m, j).start for j in ARM_JOINTS])  # for the impulse
        # contiguous addresses (the MJCF order) become slices: cheaper than fancy indexing every step
        self._qpos_idx, self._qvel_idx, self._key_qpos_idx = (
            _as_slice(self._qpos_idx),
            _as_slice(self._qvel_idx),
            _as_slice(self._key_qpos_idx),
        )
        self._key_top_site = np.array([m.site(f"key_top_{s}").id for s in range(N_KEYS)])
        self._key_cap_geom = np.array([m.geom(f"key_{s}_cap").id for s in range(N_KEYS)])
        self._key_seg_geom = np.array([[m.geom(f"key_{s}_seg_{c}").id for c in _SEGMENTS] for s in range(N_KEYS)])
        self._tip_site = m.site("fingertip").id
        # normalized action -> joint speed target (rad/s): the MJCF ctrlrange of each servo is its max speed
        self.max_joint_speed = m.actuator_ctrlrange[:, 1].copy()
        layout = self.obs_layout
        self._obs_q, self._obs_keys, self._obs_dq = layout["joint_pos"], layout["key_vectors"], layout["joint_vel"]
        self._seg_rgba = m.geom_rgba[self._key_seg_geom[0, 0]].copy()
        # episode state (overwritten by reset)
        self.key_slots = np.arange(N_KEYS)  # digit -> slot
        self.slot_digits = np.arange(N_KEYS)  # slot -> digit
        self.task: tuple[int, ...] = (0, 1, 2, 3)
        self.pressed: list[int] = []
        self._achieved = np.zeros(self.goal_size)  # encode_sequence(self.pressed), kept up to date
        self._armed = np.ones(N_KEYS, dtype=bool)  # per slot
        self._key_pressed = -1
        self._wrong_press = False
        self._digit_sites = self._key_top_site.copy()

    # ---- episode sampling ----
    def _reset_sim(self) -> None:
        rng = self.np_random
        self._deal_digits(rng.permutation(N_KEYS))
        q0 = HOME_QPOS + rng.uniform(-START_JITTER, START_JITTER, size=HOME_QPOS.shape)
        self.data.qpos[self._qpos_idx] = q0
        self.pressed = []
        self._achieved = np.zeros(self.goal_size)
        self._armed[:] = True
        self._key_pressed = -1
        self._wrong_press = False

    def _deal_digits(self, key_slots: np.ndarray) -> None:
        """Assign digit ``k`` to slot ``key_slots[k]``: the inverse map, the observed key sites and the paint follow."""
        self.key_slots = key_slots
        self.slot_digits = np.argsort(key_slots)
        self._digit_sites = self._key_top_site[key_slots]
        self._paint_keys()

    def _sample_goal(self) -> np.ndarray:
        rng = self.np_random
        digits = [int(rng.integers(N_KEYS))]
        while len(digits) < SEQUENCE_LENGTH:
            other = int(rng.integers(N_KEYS - 1))  # uniform among the 9 digits != previous
            digits.append(other + (other >= digits[-1]))
        self.task = tuple(digits)
        return self.encode_sequence(self.task)

    def _paint_keys(self) -> None:
        """Colour each key by its digit and show the digit's seven-segment glyph (rendering only)."""
        rgba = self.model.geom_rgba
        rgba[self._key_cap_geom] = DIGIT_COLORS[self.slot_digits]
        seg = np.broadcast_to(self._seg_rgba, self._key_seg_geom.shape + (4,)).copy()
        seg[..., 3] = _GLYPH_MASK[self.slot_digits]
        rgba[self._key_seg_geom.ravel()] = seg.reshape(-1, 4)

    @staticmethod
    def encode_sequence(digits) -> np.ndarray:
        """40-D goal encoding: block i (10 entries) is the one-hot of ``digits[i]``; missing steps are zeros."""
        goal = np.zeros(N_KEYS * SEQUENCE_LENGTH)
        for i, d in enumerate(digits[:SEQUENCE_LENGTH]):
            goal[N_KEYS * i + int(d)] = 1.0
        return goal

    # ---- disturbances ----
    def _plan_disturbance(self) -> None:
        """impulse: its step and joint-velocity kick (rad/s); reshuffle: its delay (steps) and new permutation."""
        rng = self.np_random
        self._steps = 0  # control steps since reset (counted until the disturbance)
        if self.disturbance == "impulse":
            self._disturb_step = int(rng.integers(IMPULSE_STEPS[0], IMPULSE_STEPS[1] + 1))
            self._disturb_kick = rng.uniform(-IMPULSE_SPEED, IMPULSE_SPEED, size=len(ARM_JOINTS))
        else:  # "reshuffle"
            self._disturb_step = int(rng.integers(RESHUFFLE_DELAY[0], RESHUFFLE_DELAY[1] + 1))  # after the first press
            self._disturb_slots = rng.permutation(N_KEYS)
            self._first_press_step = None  # the step of the first registered press, once there is one

    def _disturb(self) -> bool:
        self._steps += 1
        if self.disturbance == "impulse":
            if self._steps < self._disturb_step:
                return False
            self.data.qvel[self._arm_dofs] += self._disturb_kick
            return True
        if self._first_press_step is None:  # "reshuffle"
            if not self.pressed:
                return False
            self._first_press_step = self._steps
        if self._steps - self._first_press_step < self._disturb_step:
            return False
        if -self.data.qpos[self._key_qpos_idx].min() > REARM_DEPTH:
            return False  # a key is held down: wait until it is let go (its digit must not change under the finger)
        self._deal_digits(self._disturb_slots)
        return True

    # ---- stepping ----
    def _set_action(self, action: np.ndarray) -> None:
        self.data.ctrl[:] = action * self.max_joint_speed

    def _after_substeps(self) -> None:
        depression = -self.data.qpos[self._key_qpos_idx]
        if depression.max() < PRESS_DEPTH:  # common case: nothing pressed this step
            self._armed |= depression < REARM_DEPTH
            self._key_pressed = -1
            return
        new = self._armed & (depression > PRESS_DEPTH)
        self._armed &= ~new
        self._armed |= depression < REARM_DEPTH
        self._key_pressed = -1
        if not new.any() or self._wrong_press or len(self.pressed) >= SEQUENCE_LENGTH:
            return
        for slot in np.flatnonzero(new)[np.argsort(-depression[new])]:  # deepest first
            digit = int(self.slot_digits[slot])
            self._key_pressed = digit if self._key_pressed < 0 else self._key_pressed
            if len(self.pressed) < SEQUENCE_LENGTH and digit == self.task[len(self.pressed)]:
                self._achieved[N_KEYS * len(self.pressed) + digit] = 1.0
                self.pressed.append(digit)
            else:
                self._wrong_press = True
                break

    def _get_obs(self) -> dict[str, np.ndarray]:
        d = self.data
        # mj_step leaves site positions from the start of its last substep: refresh them so that the
        # key vectors belong to the observed joint angles (the expert recomputes the fingertip from them)
        mujoco.mj_kinematics(self.model, d)
        obs = np.empty(self.obs_layout.size)
        obs[self._obs_q] = d.qpos[self._qpos_idx]
        obs[self._obs_keys] = (d.site_xpos[self._digit_sites] - d.site_xpos[self._tip_site]).ravel()
        obs[self._obs_dq] = d.qvel[self._qvel_idx]
        return {
            "observation": obs,
            "achieved_goal": self._achieved.copy(),
            "desired_goal": self.goal.copy(),
        }

    def _get_info(self) -> dict[str, Any]:
        return {
            "is_success": len(self.pressed) == SEQUENCE_LENGTH,
            "progress": len(self.pressed),
            "key_pressed": self._key_pressed,
            "wrong_press": self._wrong_press,
        }

    # ---- goal-env API ----
    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray | float:
        """0 where the whole sequence is done (all 40 entries match), else -1; batched over leading axes."""
        mismatch = np.abs(np.asarray(achieved_goal) - np.asarray(desired_goal)).max(axis=-1) > 0.5
        reward = np.where(mismatch, -1.0, 0.0)
        return float(reward) if reward.ndim == 0 else reward

    def compute_terminated(self, achieved_goal, desired_goal, info) -> bool:
        return bool(info.get("is_success", False) or info.get("wrong_press", False))

    # ---- named helpers ----
    @property
    def progress(self) -> int:
        """Number of task digits pressed so far (0-4)."""
        return len(self.pressed)

    def fingertip_pos(self) -> np.ndarray:
        """World position (m) of the fingertip site used for pressing."""
        return self.data.site_xpos[self._tip_site].copy()

    def key_top_pos(self, digit: int) -> np.ndarray:
        """World position (m) of the top centre of digit ``digit``'s key (this episode's slot)."""
        return self.data.site_xpos[self._key_top_site[self.key_slots[digit]]].copy()

    def key_depression(self) -> np.ndarray:
        """Depression (m, >= 0) of each key, indexed by digit."""
        return -self.data.qpos[self._key_qpos_idx][self.key_slots]

    @classmethod
    def task_sketch(cls, observation: dict[str, np.ndarray]) -> np.ndarray:
        """The 4 task digits in order, decoded from ``desired_goal``'s one-hot blocks: ``(..., 4)`` int64."""
        goal = np.asarray(observation["desired_goal"])
        return goal.reshape(*goal.shape[:-1], SEQUENCE_LENGTH, N_KEYS).argmax(-1).astype(np.int64)
