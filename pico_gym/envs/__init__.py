"""The pico_gym MuJoCo environments: per task a module (the env), its expert and its task spec, beside its MJCF in pico_gym/assets."""

from pico_gym.envs.base import ObservationLayout, PicoMujocoGoalEnv, ScriptedExpert, SimulationDivergedError
from pico_gym.envs.task import DemoDefaults, FeatureSet, TaskSpec

__all__ = [
    "DemoDefaults",
    "FeatureSet",
    "ObservationLayout",
    "PicoMujocoGoalEnv",
    "ScriptedExpert",
    "SimulationDivergedError",
    "TaskSpec",
]
