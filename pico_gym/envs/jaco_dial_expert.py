"""Scripted expert of JacoDial: inverse kinematics to hover/press poses, joint-space PID torques."""

from __future__ import annotations

import mujoco
import numpy as np

from pico_gym.envs.base import ScriptedExpert
from pico_gym.envs.jaco_dial import ARM_JOINTS, HOME_QPOS, N_KEYS, SEQUENCE_LENGTH, JacoDialEnv

__all__ = ["JacoDialExpert"]

class JacoDialExpert(ScriptedExpert):
    """Hover-then-press expert, closed loop from the observation alone.

    For the next digit still to press (read from ``desired_goal``/``achieved_goal``) it
    locates the key (fingertip position from forward kinematics of its own ``MjData``
    at the observed joint angles, plus the observed key vector) and defines a *hover*
    point ``hover_height`` above the key top and a *pressed* point ``press_depth``
    below it. A Cartesian fingertip set point moves in a straight line towards the
    current goal point at ``speed`` (``press_speed`` on the way down);
    damped least-squares IK (warm started, a few iterations per step) turns it into
    arm joint angles with the hand pointing down (tilted outwards by up to
    ``max_tilt`` for the far keys, which a vertical hand cannot reach), and a
    joint-space PID controller (the integral term, clipped against wind-up, rejects
    sustained disturbances such as DART's held action noise) produces the torques.
    Fingers are held at the pointing angle. After a registered press (progress
    increased) it first rises straight up to hover height, then moves on. If the
    fingertip is pushed off the key while pressing, it rises and hovers again. The
    primitive label of every step is the next digit of the task still to press
    (after the last press: the last digit).

    Cost: about 0.1-0.2 ms per step (a few IK iterations on its own ``MjData``).
    """

    hover_height = 0.06  # m above the key top
    press_depth = 0.03  # m below the key top (the key stops at 0.018 m of travel)
    hover_tolerance = 0.02  # m: fingertip this close to the hover point -> start pressing
    lift_tolerance = 0.008  # m: fingertip this close below the hover height -> move on to the next key
    speed = 0.19  # m/s, fingertip set point between keys
    press_speed = 0.12  # m/s, fingertip set point while pressing
    max_tilt = 0.4  # rad, hand tilt from vertical at the far row
    finger_angle = 0.4  # rad, pointing configuration
    kp = np.array([400.0, 400.0, 400.0, 80.0, 80.0, 80.0, 5.0, 5.0, 5.0])  # N m / rad
    kd = np.array([15.0, 15.0, 15.0, 2.0, 2.0, 2.0, 0.0, 0.0, 0.0])  # N m s / rad
    ki = np.array([1500.0, 1500.0, 1500.0, 300.0, 300.0, 300.0, 10.0, 10.0, 10.0])  # N m / (rad s)
    integral_limit = 0.6  # the integral torque is clipped to this fraction of each gear (anti wind-up)

    def __init__(self, env):
        super().__init__(env)
        base: JacoDialEnv = self.env  # type: ignore[assignment]
        if not isinstance(base, JacoDialEnv):
            raise TypeError(f"JacoDialExpert needs a JacoDialEnv, got {type(base).__name__}")
        self._model = base.model
        self._data = mujoco.MjData(base.model)
        self._tip = base.model.site("fingertip").id
        self._hand = base.model.body("hand").id
        self._arm_dofs = np.array([base.model.joint(j).dofadr[0] for j in ARM_JOINTS])
        self._arm_qpos = np.array([base.model.joint(j).qposadr[0] for j in ARM_JOINTS])
        self._gear = base.model.actuator_gear[:, 0].copy()
        self._jacp = np.zeros((3, base.model.nv))
        self._jacr = np.zeros((3, base.model.nv))
        layout = base.obs_layout
        self._sl_q, self._sl_keys, self._sl_dq = layout["joint_pos"], layout["key_vectors"], layout["joint_vel"]
        self._dt = base.dt
        self.reset()

    def reset(self) -> None:
        self._key_tops: dict[int, np.ndarray] = {}  # digit -> key top (m), seen at rest
        self._tip_sp: np.ndarray | None = None  # Cartesian fingertip set point (m)
        self._q_sp: np.ndarray | None = None  # arm joint set point (rad)
        self._integral = np.zeros(9)  # integral torque (N m): rejects sustained disturbances
        self._phase = "hover"
        self._target_index = -1
        self._lift_goal = np.zeros(3)

    # ---- kinematics on the expert's own MjData ----
    def _fk(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fingertip position (m) and hand approach axis for arm angles ``q_arm``."""
        d = self._data
        d.qpos[self._arm_qpos] = q_arm
        mujoco.mj_kinematics(self._model, d)
        mujoco.mj_comPos(self._model, d)
        return d.site_xpos[self._tip].copy(), d.xmat[self._hand].reshape(3, 3)[:, 2].copy()

    def approach_axis(self, point: np.ndarray) -> np.ndarray:
        """Desired hand axis at fingertip ``point``: down, tilted outwards with the distance from the base."""
        r = float(np.hypot(point[0], point[1]))
        tilt = self.max_tilt * float(np.clip((r - 0.42) / 0.29, 0.0, 1.0))
        radial = point[:2] / max(r, 1e-6)
        return np.array([np.sin(tilt) * radial[0], np.sin(tilt) * radial[1], -np.cos(tilt)])

    def solve_ik(self, target: np.ndarray, q_init: np.ndarray, iters: int = 150, tol: float = 2e-4) -> np.ndarray:
        """Arm angles (rad) putting the fingertip at ``target`` (m) along ``approach_axis(target)``."""
        q = q_init.copy()
        axis = self.approach_axis(target)
        for _ in range(iters):
            p, z = self._fk(q)
            err = np.concatenate([target - p, np.cross(z, axis)])
            if np.abs(err).max() < tol:
                break
            mujoco.mj_jacSite(self._model, self._data, self._jacp, self._jacr, self._tip)
            jac = np.vstack([self._jacp[:, self._arm_dofs], self._jacr[:, self._arm_dofs]])
            pinv = jac.T @ np.linalg.inv(jac @ jac.T + 1e-3 * np.eye(6))
            # 6-DoF arm, 5 constraints: the spare DoF stays near the home posture
            dq = pinv @ err + (np.eye(6) - pinv @ jac) @ (0.05 * (HOME_QPOS[:6] - q))
            q += dq * min(1.0, 0.3 / max(np.abs(dq).max(), 1e-9))
        return q

    def _start_lift(self, tip: np.ndarray, hover: np.ndarray) -> None:
        """Rise straight up from the fingertip to the height of ``hover`` (no sideways motion near the keys)."""
        self._phase = "lift"
        self._tip_sp = tip.copy()  # from where the fingertip is, not from the (lower) press goal
        self._lift_goal = np.array([tip[0], tip[1], hover[2]])

    # ---- policy ----
    def _act(self, obs):
        o = obs["observation"]
        q, dq = o[self._sl_q], o[self._sl_dq]
        keys = o[self._sl_keys].reshape(N_KEYS, 3)
        desired = obs["desired_goal"].reshape(SEQUENCE_LENGTH, N_KEYS)
        achieved = obs["achieved_goal"].reshape(SEQUENCE_LENGTH, N_KEYS)
        progress = int(np.count_nonzero(achieved.max(axis=1) > 0.5))
        digit = int(np.argmax(desired[min(progress, SEQUENCE_LENGTH - 1)]))
        tip, _ = self._fk(q[:6])
        if self._tip_sp is None:
            self._tip_sp, self._q_sp = tip.copy(), q[:6].copy()
        for k in range(N_KEYS):  # remember where each key top is while it is up
            if k not in self._key_tops or keys[k, 2] + tip[2] > self._key_tops[k][2]:
                self._key_tops[k] = tip + keys[k]

        up = np.array([0.0, 0.0, self.hover_height])
        if progress != self._target_index:  # a press registered (or first step)
            if self._target_index >= 0:
                self._start_lift(tip, self._key_tops[int(np.argmax(desired[self._target_index]))] + up)
            self._target_index = progress

        speed = self.speed
        if self._phase == "lift":
            goal = self._lift_goal
            if progress < SEQUENCE_LENGTH and tip[2] > goal[2] - self.lift_tolerance:
                self._phase = "hover"
        if progress < SEQUENCE_LENGTH and self._phase != "lift":
            hover = self._key_tops[digit] + up
            if self._phase == "hover" and np.linalg.norm(tip - hover) < self.hover_tolerance:
                self._phase = "press"
            elif self._phase == "press" and np.linalg.norm((tip - hover)[:2]) > 2 * self.hover_tolerance:
                self._start_lift(tip, hover)  # pushed off the key: back up, then hover again
            if self._phase == "lift":
                goal = self._lift_goal
            elif self._phase == "press":
                goal, speed = self._key_tops[digit] - np.array([0.0, 0.0, self.press_depth]), self.press_speed
            else:
                goal = hover

        # straight-line Cartesian set point -> IK (warm start) -> joint PD torques
        delta = goal - self._tip_sp
        dist = float(np.linalg.norm(delta))
        max_step = speed * self._dt
        self._tip_sp = goal.copy() if dist <= max_step else self._tip_sp + delta * (max_step / dist)
        self._q_sp = self.solve_ik(self._tip_sp, self._q_sp, iters=8, tol=5e-4)
        q_ref = np.concatenate([self._q_sp, np.full(3, self.finger_angle)])
        error = q_ref - q
        limit = self.integral_limit * self._gear
        self._integral = np.clip(self._integral + self.ki * error * self._dt, -limit, limit)
        torque = self.kp * error + self._integral - self.kd * dq
        return torque / self._gear, digit if progress < SEQUENCE_LENGTH else int(np.argmax(desired[-1]))
