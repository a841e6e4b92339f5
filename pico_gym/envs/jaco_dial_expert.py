"""Scripted expert of JacoDial: a stateless Cartesian velocity field, damped least squares to joint speeds."""

from __future__ import annotations

import mujoco
import numpy as np

from pico_gym.envs.base import ScriptedExpert
from pico_gym.envs.jaco_dial import ARM_JOINTS, HOME_QPOS, N_KEYS, SEQUENCE_LENGTH, JacoDialEnv

__all__ = ["JacoDialExpert", "smoothstep"]


def smoothstep(x, lo: float, hi: float):
    """0 below ``lo``, 1 above ``hi``, the cubic ``3u^2 - 2u^3`` in between (C1 smooth)."""
    u = np.clip((np.asarray(x, dtype=np.float64) - lo) / (hi - lo), 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


class JacoDialExpert(ScriptedExpert):
    """Hover-then-press expert whose action is a fixed function of (paper state, target digit).

    The target digit ``k`` is the next digit of the task still to press (read from
    ``desired_goal``/``achieved_goal``); it is also the step's primitive label (after
    the last press: the last digit). Everything else comes from the 39-D paper state
    ``observation[:39]`` alone: the fingertip position ``p`` is the forward kinematics
    of the observed joint angles on the expert's own ``MjData`` and the key top is
    ``p + v_k`` (``v_k`` the observed fingertip-to-key vector of digit ``k``). There
    are no set points, integrators, warm starts, counters or velocity feedback: the
    same (observation, goal) always gives the same action, whatever the observation's
    joint-velocity slice ([`action_for`][pico_gym.envs.jaco_dial_expert.JacoDialExpert.action_for] is the pure function).

    With ``d`` the horizontal distance and ``h`` the height of the fingertip above the
    key top, the fingertip follows a smooth velocity field:

    * aim height ``z*(d)``: ``-press_depth`` (a press) within ``press_radius`` of the key
      centre, ``hover_height`` from ``hover_radius`` on, plus ``slope x (d -
      hover_radius)`` further out (a cone over the key: farther keys are approached
      from higher up, and the fingertip glides down onto the key); being pushed off
      the key while pressing raises the aim again by itself;
    * vertical speed ``speed_z tanh(gain_z (z* - h) / speed_z)``;
    * horizontal velocity towards the key centre, ``speed_xy tanh(gain_xy d / speed_xy)``,
      slowed to ``low_speed_fraction`` while the fingertip is more than
      ``clear_height`` below the aim height away from the target key (right after a
      press: it leaves the pressed key rising steeply, already heading for the next).

    The fingertip velocity goes to joints 1-3 by damped least squares of the 3x3
    position Jacobian (``dls_damping``); the wrist joints 4-6 follow a posture term
    towards ``HOME_QPOS`` (``wrist_gain``) and the fingers one towards
    ``finger_angle`` (pointing, ``finger_gain``, tanh-saturated). The arm's joint
    speeds are divided by the env's max joint speeds and, where one exceeds 1,
    scaled down together (keeping the direction). A registered press makes the next
    digit the target, whose field lifts the fingertip off the pressed key.

    Being a function of the current observation only, it follows the env's disturbances by
    itself: after an ``"impulse"`` the field brings the fingertip back from wherever it was
    thrown; after a ``"reshuffle"`` the target's key vector already points to its new key,
    and the field (up from the keys, over to the target, down) goes over the other keys (no wrong
    press in ``benchmarks/expert_success.py --env pico_gym/JacoDial-v0 --disturbance reshuffle``).

    Cost: about 30 us per step (one FK + Jacobian on its own ``MjData``).
    """

    press_depth = 0.03  # m below the key top (the key stops at 0.018 m of travel)
    hover_height = 0.08  # m above the key top, near the key
    press_radius = 0.03  # m: aim fully at the pressed point within this horizontal distance
    hover_radius = 0.055  # m: aim at hover height from this horizontal distance on
    slope = 0.3  # aim height gained per m of horizontal distance beyond hover_radius
    clear_height = 0.08  # m below the aim height at which the horizontal speed is reduced most
    low_speed_fraction = 0.7  # horizontal speed fraction when far below the aim height, away from the key
    gain_xy = 8.0  # 1/s
    speed_xy = 0.3  # m/s, smooth limit of the horizontal fingertip speed
    gain_z = 8.0  # 1/s
    speed_z = 0.8  # m/s, smooth limit of the vertical fingertip speed
    dls_damping = 0.03  # damped least-squares lambda (m)
    wrist_gain = 4.0  # 1/s, wrist joints 4-6 towards HOME_QPOS
    finger_angle = 0.4  # rad, pointing configuration
    finger_gain = 5.0  # 1/s

    def __init__(self, env):
        super().__init__(env)
        base: JacoDialEnv = self.env  # type: ignore[assignment]
        if not isinstance(base, JacoDialEnv):
            raise TypeError(f"JacoDialExpert needs a JacoDialEnv, got {type(base).__name__}")
        self._model = base.model
        self._data = mujoco.MjData(base.model)
        self._tip = base.model.site("fingertip").id
        self._arm_dofs = np.array([base.model.joint(j).dofadr[0] for j in ARM_JOINTS[:3]])
        self._arm_qpos = np.array([base.model.joint(j).qposadr[0] for j in ARM_JOINTS])
        self._max_speed = base.max_joint_speed.copy()
        self._jacp = np.zeros((3, base.model.nv))
        layout = base.obs_layout
        self._sl_q, self._sl_keys = layout["joint_pos"], layout["key_vectors"]

    # ---- kinematics on the expert's own MjData ----
    def _kinematics(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fingertip position (m) and its 3x3 Jacobian w.r.t. joints 1-3 at arm angles ``q_arm``."""
        m, d = self._model, self._data
        d.qpos[self._arm_qpos] = q_arm
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, self._jacp, None, self._tip)
        return d.site_xpos[self._tip].copy(), self._jacp[:, self._arm_dofs]

    def fingertip_velocity(self, rel: np.ndarray) -> np.ndarray:
        """Desired fingertip velocity (m/s) for fingertip-minus-key-top ``rel`` (m): the velocity field."""
        dist = float(np.hypot(rel[0], rel[1]))
        h = float(rel[2])
        near = smoothstep(dist, self.press_radius, self.hover_radius)
        ramp = dist - self.hover_radius
        ramp = 0.5 * (ramp + np.sqrt(ramp * ramp + 0.02**2))  # smooth max(0, ramp)
        z_aim = -self.press_depth + near * (self.hover_height + self.press_depth) + self.slope * ramp
        vz = self.speed_z * np.tanh(self.gain_z * (z_aim - h) / self.speed_z)
        away = smoothstep(dist, self.hover_radius, self.hover_radius + 0.03)
        low = 1.0 - smoothstep(h - z_aim, -self.clear_height, 0.0)
        gate = 1.0 - away * low * (1.0 - self.low_speed_fraction)
        if dist < 1e-9:
            return np.array([0.0, 0.0, vz])
        v_xy = (-rel[:2] / dist) * (self.speed_xy * np.tanh(self.gain_xy * dist / self.speed_xy) * gate)
        return np.array([v_xy[0], v_xy[1], vz])

    def action_for(self, state: np.ndarray, digit: int) -> np.ndarray:
        """Normalized joint-speed action for the paper state ``state[:39]`` and target ``digit`` (pure function)."""
        q = state[self._sl_q]
        _, jac = self._kinematics(q[:6])
        v = self.fingertip_velocity(-state[self._sl_keys][3 * digit : 3 * digit + 3])
        dq = jac.T @ np.linalg.solve(jac @ jac.T + self.dls_damping**2 * np.eye(3), v)
        wrist = self.wrist_gain * (HOME_QPOS[3:6] - q[3:6])
        arm = np.concatenate([dq, wrist]) / self._max_speed[:6]
        peak = float(np.abs(arm).max())
        if peak > 1.0:
            arm /= peak
        fingers = np.tanh(self.finger_gain * (self.finger_angle - q[6:9]) / self._max_speed[6:])
        return np.concatenate([arm, fingers])

    @staticmethod
    def target_digit(desired_goal: np.ndarray, achieved_goal: np.ndarray) -> int:
        """The next task digit still to press (the last digit once the task is done)."""
        desired = np.asarray(desired_goal).reshape(SEQUENCE_LENGTH, N_KEYS)
        achieved = np.asarray(achieved_goal).reshape(SEQUENCE_LENGTH, N_KEYS)
        progress = int(np.count_nonzero(achieved.max(axis=1) > 0.5))
        return int(np.argmax(desired[min(progress, SEQUENCE_LENGTH - 1)]))

    # ---- policy ----
    def _act(self, obs):
        digit = self.target_digit(obs["desired_goal"], obs["achieved_goal"])
        return self.action_for(obs["observation"], digit), digit
