"""The pico_gym MuJoCo environments (one module per task, beside its MJCF in pico_gym/assets)."""

from pico_gym.envs.base import ObservationLayout, PicoMujocoGoalEnv, ScriptedExpert, SimulationDivergedError

__all__ = ["ObservationLayout", "PicoMujocoGoalEnv", "ScriptedExpert", "SimulationDivergedError"]
