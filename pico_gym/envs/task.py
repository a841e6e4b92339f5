"""What an env tells the rest of the project about its task: [`TaskSpec`][pico_gym.envs.task.TaskSpec].

Each env class carries one as its ``task_spec`` class attribute, beside the MJCF,
the observation layout and the expert; [`pico_gym.task_spec`][pico_gym.task_spec] finds it
through the env's Gymnasium registry entry. Collection reads the DART defaults
and splits from it, the trainers read the feature sets, the default policy
mode and the per-method training defaults. So a new env is one module (its
class with a ``task``) and one ``gym.register`` call: nothing in ``trainers/``
names an env.

An id that is not a pico_gym env (a foreign Minari dataset) gets
`GENERIC_TASK`: the whole observation and both goals as the state, no
training defaults.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

__all__ = ["FeatureSet", "GENERIC_TASK", "DemoDefaults", "TaskSpec"]

OBSERVATION = "observation"


@dataclasses.dataclass(frozen=True)
class FeatureSet:
    """A named choice of state features: ``parts`` = ``((obs key, field names or None = all), ...)``.

    Field names refer to the env's observation layout (only for the
    ``"observation"`` key); goal vectors are always taken whole.

    ``slots`` optionally names one observation field of the set that is made
    of one equal chunk per primitive, chunk ``k`` belonging to primitive ``k``
    (the dial's ``key_vectors``: chunk ``k`` is the vector to digit ``k``'s
    key). PICO's weight-shared ``slots`` metacontroller uses it; everything
    else sees an ordinary feature vector.

    ``meta_exclude`` names observation fields of the set that PICO's
    metacontroller does not see (the primitives do): traces of the
    demonstrator's own previous commands, which let a metacontroller copy the
    expert's switches one step late instead of inferring them
    (docs/methods.md, "Hiding command traces").

    ``absent`` = ``((label, size), ...)``: quantities that another env of the
    task's ``family`` has under this set's name and this env does not, placed
    after ``parts`` as zeros, so that the vector reads like the family
    member's (the reach-grasp-lift task has no place target). The primitives a
    library pretrains on this env get zero weights on them: they read only
    what the env has, and a primitive added on the other env may use them.
    """

    name: str
    description: str
    parts: tuple[tuple[str, tuple[str, ...] | None], ...]
    slots: str | None = None
    meta_exclude: tuple[str, ...] = ()
    absent: tuple[tuple[str, int], ...] = ()


#: every observation and both goals: the state of an env that names no better set
FULL = FeatureSet(
    "full",
    "observation, achieved_goal and desired_goal",
    ((OBSERVATION, None), ("achieved_goal", None), ("desired_goal", None)),
)


@dataclasses.dataclass(frozen=True)
class DemoDefaults:
    """How demonstrations of the env are collected by default (``pico-train collect``, `pico_gym.datasets.collect`).

    DART noise (Laskey et al. 2017): each episode draws one level from ``noise_levels`` (a fraction of the
    action range, the std of Gaussian noise added to the *executed* action), and each noise sample is held
    for a number of steps drawn uniformly from ``hold_steps`` (``(1, 1)``: fresh noise every step).
    ``splits`` are the fractions of the demos in each named split.
    """

    episodes: int = 100
    noise_levels: tuple[float, ...] = (0.0, 0.1, 0.2)
    hold_steps: tuple[int, int] = (1, 1)
    splits: Mapping[str, float] = dataclasses.field(default_factory=lambda: {"train": 0.8, "test": 0.2})


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """An env's task facts for collection and training.

    Attributes:
        feature_sets: named state feature sets ([`FeatureSet`][pico_gym.envs.task.FeatureSet]), ``pico-train fit --features NAME``.
        default_features: the set used when none is asked for (the paper's protocol).
        demos: the default collection settings ([`DemoDefaults`][pico_gym.envs.task.DemoDefaults]).
        policy_mode: PICO's default closed-loop mode: ``"blend"`` (``sum_k lambda_k pi_k(s)``, the paper's)
            or ``"argmax"`` (run the most likely primitive alone).
        training: per-method defaults, ``{method name: {config field: value}}`` (the method names of
            ``pico-train fit --method``; ``"pico"`` also covers discovery, and ``"discover"`` adds the settings of
            discovery's own search, e.g. ``{"search": "em", "split": True}``); they sit under presets, JSON
            configs and command-line options.
        family: envs that share primitives (the same robot, actions and behaviours) name the same family;
            a feature set of one name means the same vector on each of them, so a primitive library
            trained on one env is used on another of its family (``pico-train fit --library``,
            ``library add``), its feature set resolved on that env. ``None``: the env shares with none.
    """

    feature_sets: Mapping[str, FeatureSet]
    default_features: str = "full"
    demos: DemoDefaults = dataclasses.field(default_factory=DemoDefaults)
    policy_mode: str = "blend"
    training: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)
    family: str | None = None

    def __post_init__(self):
        for name, fs in self.feature_sets.items():
            if fs.name != name:
                raise ValueError(f"feature set {fs.name!r} is filed under the name {name!r}")
        if self.default_features not in self.feature_sets:
            raise ValueError(
                f"default_features {self.default_features!r} is not one of the feature sets {sorted(self.feature_sets)}"
            )
        if self.policy_mode not in ("blend", "argmax"):
            raise ValueError(f"policy_mode must be 'blend' or 'argmax', got {self.policy_mode!r}")

    def feature_set(self, name: str) -> FeatureSet:
        """The feature set ``name`` (``KeyError`` listing the valid names)."""
        if name not in self.feature_sets:
            raise KeyError(f"unknown feature set {name!r}; valid: {sorted(self.feature_sets)}")
        return self.feature_sets[name]

    def training_defaults(self, *names: str) -> dict[str, Any]:
        """The env's training defaults under the first of ``names`` it has (a method's name, then its family:
        ``taco-mlp``, ``taco``); ``{}`` if none."""
        return dict(next((self.training[n] for n in names if n in self.training), {}))


#: the task spec of any id that is not a pico_gym env: the whole flattened observation (and goals, if any)
GENERIC_TASK = TaskSpec(
    feature_sets={
        "full": FULL,
        "observation": FeatureSet("observation", "the observation vector only", ((OBSERVATION, None),)),
    },
    default_features="full",
)
