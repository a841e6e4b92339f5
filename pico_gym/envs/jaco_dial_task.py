"""The Jaco dial task's facts for collection and training ([`TaskSpec`][pico_gym.envs.task.TaskSpec])."""

from __future__ import annotations

from pico_gym.envs.task import FULL, OBSERVATION, DemoDefaults, FeatureSet, TaskSpec

__all__ = ["DIAL_TASK"]

_JOINTS_KEYS = (OBSERVATION, ("joint_pos", "key_vectors"))
_CONTROL = (_JOINTS_KEYS, ("desired_goal", None), ("achieved_goal", None))
#: short demos (about 200 steps): recurrent methods train on full sequences, 32 demos a batch
_RECURRENT = {"window": None, "batch_size": 32, "epochs": 80}

DIAL_TASK = TaskSpec(
    feature_sets={
        "paper": FeatureSet(
            "paper",
            "the paper's 39-D state: 9 joint angles + 10 fingertip-to-key vectors (no task: the next key must be inferred)",
            (_JOINTS_KEYS,),
            slots="key_vectors",
        ),
        "control": FeatureSet(
            "control",
            "the 39-D state + the task sequence (desired_goal) and progress (achieved_goal); no joint velocities: "
            "with velocity servos they trace the previous command, and primitives that see them copy it",
            _CONTROL,
        ),
        "control-slots": FeatureSet(
            "control-slots",
            "the 'control' set with key_vectors as its slot field: slot-input primitives (`pretrain --primitive-inputs slot`) read "
            "the joint angles, the task and its progress, and their own key's vector only",
            _CONTROL,
            slots="key_vectors",
        ),
        "full": FULL,
    },
    default_features="paper",
    # the original dial data (TACO's): each noise sample held for 5-30 steps; 1200 training and 280 test demos
    demos=DemoDefaults(
        episodes=1480,
        noise_levels=(0.0, 0.2, 0.3),
        hold_steps=(5, 30),
        splits={"train": 1200 / 1480, "test": 280 / 1480},
    ),
    # the blend of two key-pressing primitives presses between the keys: run the most likely one alone
    policy_mode="argmax",
    # epoch budgets that fit 5 seeds on 2 CPU cores (the references trained TACO 400, CTC 200 epochs)
    training={
        "pico": _RECURRENT,
        "bc": _RECURRENT,
        "taco": {"epochs": 8, "patience": 3},
        "ctc": {"epochs": 10, "patience": 3, "bc_epochs": 10},
        # CompILE: one LSTM pass per segment (4), a Python loop over the steps: 1.2 s a batch of 16 demos on one core
        "compile": {"epochs": 10, "patience": 3, "batch_size": 32},
        # OMPN steps its memory once per control step (a Python loop): about 50 s an epoch of the 1200 demos on one core;
        # the sketch through a GRU: the sum of its digit embeddings cannot tell which key comes first
        "ompn": {"epochs": 16, "patience": 4, "task": "gru"},
        # `discover` / `library add`: hard EM with the library frozen, each count also splitting a gap primitive in two
        # (one grown primitive averages several missing digits: docs/results.md, the dial count)
        "discover": {"search": "em", "split": True},
    },
)
