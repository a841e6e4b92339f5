"""PICO: a recurrent metacontroller blending a library of behavior primitives (the paper's method).

Model (paper Fig. 6), on normalized states ``s_t`` and actions:

* metacontroller: FC(ReLU) encoder -> GRU/LSTM -> FC -> softmax over the ``K``
  primitives, giving ``lambda_t = p(pi | s_<=t)`` and the latent ``h_t``;
* primitive library: ``K`` FC(ReLU) networks with a linear last layer,
  ``pi_k(s_t) -> a``, evaluated as one batched op (:class:`~trainers.nets.StackedMLP`);
* blended action ``a_hat_t = sum_k lambda_t[k] pi_k(s_t)``; label ``argmax_k lambda_t[k]``.

The loss is the masked squared error of ``a_hat_t`` against the recorded
action, nothing else (no label term). The primitives are in two groups: the
pretrained ``library`` (loaded from ``pico-train pretrain``, frozen by default;
``missing`` names are dropped from it) and ``gap`` primitives, randomly
initialized and always trained. Gap discovery = a library with missing
primitives plus ``new_primitives`` gap primitives; fully unsupervised = no
library at all.

With ``bidirectional=True`` the metacontroller sees the whole demonstration
(offline segmentation only; such a model is not a policy).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn

from pico_gym import datasets
from trainers.bc import PretrainConfig, balanced_primitive_mse, step_batches
from trainers.checkpoint import CheckpointError, TrainedModel
from trainers.data import Normalizer, default_feature_set, feature_field_indices, fit_state_normalizer, make_splits, resolve_features
from trainers.nets import RecurrentEncoder, SlotRecurrentEncoder, StackedMLP
from trainers.training import TrainConfig

__all__ = ["PicoConfig", "PicoModel", "PicoOutput", "blend_actions", "build_pico", "env_defaults", "fit_pico", "mixture_mse", "mixture_nll", "refit_gap_primitives"]


@dataclasses.dataclass
class PicoConfig(TrainConfig):
    """PICO: recurrent metacontroller + primitive library, trained on reconstruction MSE only."""

    library: str | None = None
    """pretrained primitive library (library.pt or its run folder from `pico-train pretrain`); none = all primitives new"""
    missing: tuple[str, ...] = ()
    """primitive names to remove from the library (gap discovery), e.g. --missing grasp"""
    new_primitives: int | None = None
    """randomly initialized gap primitives to add (default: number of --missing, or all the dataset's primitives without a library)"""
    freeze_library: bool = True
    """keep the pretrained library's weights fixed (else fine-tune them)"""
    encoder: tuple[int, ...] = (128,)
    """metacontroller FC(ReLU) encoder layer sizes"""
    hidden: int = 128
    """metacontroller recurrent state size"""
    cell: str = "gru"
    """metacontroller recurrent cell: gru or lstm"""
    bidirectional: bool = False
    """bidirectional metacontroller (offline segmentation only: sees the future, cannot be a policy)"""
    metacontroller: str | None = None
    """metacontroller architecture: 'flat' (one encoder over the whole state, the paper) or 'slots' (one encoder and recurrent cell shared by the primitives, primitive k reading the shared features + its own chunk of the feature set's slot field, e.g. digit k's key vector: equivariant to the dial's key shuffling); default: 'slots' when the feature set declares a slot field and the primitives are the dataset's, in order (a full library), else 'flat'"""
    meta_exclude: tuple[str, ...] = ()
    """observation fields the metacontroller does not see (the primitives still do), e.g. --meta-exclude gripper_target arm_servo_error: hides traces of the expert's own previous commands, the 'copycat' cue of causal confusion (docs/trainers.md); added to the feature set's own list (the Husky 'control' set hides its command traces); flat metacontroller only"""
    primitive_hidden: tuple[int, ...] = (256, 256)
    """hidden layer sizes of new primitives when there is no library (with a library its sizes are used)"""
    loss: str = "blend"
    """reconstruction loss: 'blend' = squared error of the blended action (the paper); 'mixture' = lambda-weighted squared error of each primitive's action; 'nll' = mixture-of-Gaussians negative log-likelihood, a soft minimum of the primitives' errors (best for gap discovery, docs/trainers.md)"""
    sigma: float = 0.5
    """with --loss nll: std of each primitive's Gaussian action likelihood, in normalized action units"""
    refit_epochs: int = 0
    """after fitting, retrain the gap primitives by BC on the training steps the metacontroller labels as theirs (an EM M-step: no ground-truth labels; pretraining's per-step loss, 256 steps per batch, early-stopped on the same loss over the validation demos' steps) for at most this many epochs; 0 = off"""
    eval_batch_size: int = 32
    """episodes per batch when evaluating whole test episodes"""

    def __post_init__(self):
        if self.loss not in ("blend", "mixture", "nll"):
            raise ValueError(f"loss must be 'blend', 'mixture' or 'nll', got {self.loss!r}")
        if self.cell not in ("gru", "lstm"):
            raise ValueError(f"cell must be 'gru' or 'lstm', got {self.cell!r}")
        if self.refit_epochs < 0:
            raise ValueError(f"refit_epochs must be >= 0, got {self.refit_epochs}")
        if self.metacontroller not in (None, "flat", "slots"):
            raise ValueError(f"metacontroller must be 'flat' or 'slots', got {self.metacontroller!r}")


def mixture_mse(lam: torch.Tensor, primitive_actions: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``sum_k lam_k * mean_a (pi_k(s) - a)^2`` averaged over real steps: each primitive is scored on its own action.

    Still a pure reconstruction loss (no labels); unlike the blended loss it
    cannot be lowered by two primitives jointly cancelling their errors, so the
    gap primitive learns the missing behaviour itself rather than a residual.
    """
    err = ((primitive_actions - target.unsqueeze(-2)) ** 2).mean(-1)
    per_step = (lam * err).sum(-1)
    m = mask.to(per_step.dtype)
    return (per_step * m).sum() / m.sum().clamp(min=1.0)


def mixture_nll(logits: torch.Tensor, primitive_actions: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, sigma: float) -> torch.Tensor:
    """Negative log-likelihood of the action under the mixture ``sum_k lam_k N(pi_k(s), sigma^2 I)``, in MSE units.

    ``-(2 sigma^2 / A) log sum_k lam_k exp(-|pi_k(s) - a|^2 / (2 sigma^2))`` per step (constants dropped):
    a soft minimum of the primitives' errors. Each primitive's gradient is weighted by its posterior
    responsibility, which grows with how well it explains the action, so a new primitive that fits steps the
    library explains badly takes them over even while the metacontroller still gives it little weight.
    """
    sq = ((primitive_actions - target.unsqueeze(-2)) ** 2).sum(-1)
    two_var = 2.0 * sigma * sigma
    per_step = -torch.logsumexp(torch.log_softmax(logits, -1) - sq / two_var, -1) * (two_var / target.shape[-1])
    m = mask.to(per_step.dtype)
    return (per_step * m).sum() / m.sum().clamp(min=1.0)


def env_defaults(env_id: str) -> dict[str, Any]:
    """Per-env defaults: long Husky demos use 200-step truncated BPTT; dial demos train as full sequences."""
    if "Husky" in env_id:
        return {"window": 200, "batch_size": 8, "epochs": 60}
    if "Dial" in env_id:
        return {"window": None, "batch_size": 32, "epochs": 80}
    return {}


def blend_actions(lam: torch.Tensor, primitive_actions: torch.Tensor) -> torch.Tensor:
    """``a_hat = sum_k lam[..., k] * primitive_actions[..., k, :]``."""
    return torch.einsum("...k,...ka->...a", lam, primitive_actions)


@dataclasses.dataclass
class PicoOutput:
    """What :meth:`PicoModel.forward` returns (normalized action units)."""

    action: torch.Tensor
    """blended action ``(B, T, A)``"""
    lam: torch.Tensor
    """primitive distribution ``(B, T, K)``"""
    logits: torch.Tensor
    """pre-softmax scores ``(B, T, K)``"""
    h: torch.Tensor
    """latent embedding (recurrent outputs) ``(B, T, H)``"""
    primitive_actions: torch.Tensor
    """each primitive's action ``(B, T, K, A)``"""
    state: torch.Tensor
    """final recurrent state (pass back to continue the sequences)"""


class PicoModel(nn.Module):
    """Metacontroller + primitives; ``forward(states, mask, state) -> PicoOutput``."""

    def __init__(
        self,
        state_size: int,
        action_size: int,
        library_names: Sequence[str],
        gap_names: Sequence[str],
        encoder: Sequence[int] = (128,),
        hidden: int = 128,
        cell: str = "gru",
        primitive_hidden: Sequence[int] = (256, 256),
        bidirectional: bool = False,
        freeze_library: bool = True,
        slots: Sequence[int] | None = None,
        meta_inputs: Sequence[int] | None = None,
    ):
        super().__init__()
        self.library_names, self.gap_names = list(library_names), list(gap_names)
        self.num_primitives = len(self.library_names) + len(self.gap_names)
        if self.num_primitives < 1:
            raise ValueError("PICO needs at least one primitive (library or new)")
        self.causal = not bidirectional
        self.slots = None if slots is None else (int(slots[0]), int(slots[1]))
        self.meta_inputs = None if meta_inputs is None else [int(i) for i in meta_inputs]
        if self.meta_inputs is not None:
            if self.slots is not None:
                raise ValueError("meta_inputs (--meta-exclude) needs the flat metacontroller")
            if not self.meta_inputs or min(self.meta_inputs) < 0 or max(self.meta_inputs) >= state_size:
                raise ValueError(f"meta_inputs must be non-empty indices into the {state_size}-D state, got {self.meta_inputs}")
            # not persistent: the state dict (and old checkpoints) stay the same; the indices live in the kwargs
            self.register_buffer("_meta_index", torch.tensor(self.meta_inputs, dtype=torch.long), persistent=False)
        if self.slots is None:
            meta_size = state_size if self.meta_inputs is None else len(self.meta_inputs)
            self.metacontroller = RecurrentEncoder(meta_size, encoder, hidden, cell=cell, bidirectional=bidirectional)
            self.head = nn.Linear(self.metacontroller.out_size, self.num_primitives)
        else:
            # slot k's score from its own recurrent embedding and the slot mean (permutation invariant context)
            self.metacontroller = SlotRecurrentEncoder(state_size, self.slots, self.num_primitives, encoder, hidden, cell=cell, bidirectional=bidirectional)
            self.head = nn.Linear(2 * self.metacontroller.out_size, 1)
        nn.init.zeros_(self.head.bias)  # start from a uniform blend
        self.library = StackedMLP(len(self.library_names), state_size, primitive_hidden, action_size)
        self.gap = StackedMLP(len(self.gap_names), state_size, primitive_hidden, action_size)
        self.library.requires_grad_(not freeze_library)

    @property
    def primitive_names(self) -> list[str]:
        return self.library_names + self.gap_names

    def initial_state(self, batch: int) -> torch.Tensor:
        return self.metacontroller.initial_state(batch)

    def primitive_actions(self, states: torch.Tensor) -> torch.Tensor:
        """``(..., F) -> (..., K, A)``: library primitives first, then gap primitives."""
        parts = [m(states) for m in (self.library, self.gap) if m.num > 0]
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-2)

    def forward(self, states: torch.Tensor, mask: torch.Tensor | None = None, state: torch.Tensor | None = None) -> PicoOutput:
        meta_states = states if self.meta_inputs is None else states.index_select(-1, self._meta_index)
        h, new_state = self.metacontroller(meta_states, mask, state)
        if self.slots is None:
            logits = self.head(h)
        else:  # h: (B, T, K, H)
            logits = self.head(torch.cat([h, h.mean(-2, keepdim=True).expand_as(h)], -1)).squeeze(-1)
            h = h.flatten(-2)
        lam = torch.softmax(logits, dim=-1)
        prim = self.primitive_actions(states)
        return PicoOutput(blend_actions(lam, prim), lam, logits, h, prim, new_state)


def build_pico(cfg: PicoConfig, dataset: datasets.DemoDataset, train_idx: np.ndarray) -> TrainedModel:
    """Create the (untrained) PICO model for ``dataset``: load/trim the library, add gap primitives, fit normalizers."""
    names = dataset.primitive_names
    if cfg.library is not None:
        lib = TrainedModel.load(cfg.library)
        if lib.kind != "library":
            raise CheckpointError(f"{cfg.library}: expected a primitive library from `pico-train pretrain`, got a {lib.kind!r} checkpoint")
        if lib.env_id != dataset.env_id:
            raise ValueError(f"library was trained on {lib.env_id}, dataset is {dataset.env_id}")
        if cfg.features is not None and cfg.features != lib.features.name:
            raise ValueError(f"--features {cfg.features!r} differs from the library's feature set {lib.features.name!r}")
        if sorted(int(i) for i in train_idx) != sorted(int(i) for i in lib.train_episodes):
            raise ValueError(
                "the library was pretrained on a different train split than this fit uses "
                "(pass the same --split-seed to pretrain and fit, and the same dataset)"
            )
        unknown = [m for m in cfg.missing if m not in lib.primitive_names]
        if unknown:
            raise ValueError(f"--missing {unknown} not in the library's primitives {lib.primitive_names}")
        keep = [i for i, n in enumerate(lib.primitive_names) if n not in cfg.missing]
        features, state_norm, action_norm = lib.features, lib.state_norm, lib.action_norm
        lib_names = [lib.primitive_names[i] for i in keep]
        prim_hidden = tuple(lib.model.hidden)
        n_new = len(cfg.missing) if cfg.new_primitives is None else cfg.new_primitives
        lib_net = lib.model.select(keep)
    else:
        if cfg.missing:
            raise ValueError("--missing needs a --library to remove primitives from")
        features = resolve_features(dataset, cfg.features or default_feature_set(dataset.env_id))
        train_eps = [dataset.episodes[i] for i in train_idx]
        state_norm = fit_state_normalizer(features, train_eps)
        action_norm = Normalizer.fit([e.actions for e in train_eps])
        lib_names, prim_hidden, lib_net = [], tuple(cfg.primitive_hidden), None
        n_new = len(names) if cfg.new_primitives is None else cfg.new_primitives
    gap_names = [f"new_{i}" for i in range(n_new)]
    kwargs = {
        "state_size": features.size,
        "action_size": int(dataset.episodes[0].actions.shape[1]),
        "library_names": lib_names,
        "gap_names": gap_names,
        "encoder": list(cfg.encoder),
        "hidden": cfg.hidden,
        "cell": cfg.cell,
        "primitive_hidden": list(prim_hidden),
        "bidirectional": cfg.bidirectional,
        "freeze_library": cfg.freeze_library,
        "slots": _slot_range(cfg, features, lib_names + gap_names, names),
    }
    exclude = tuple(dict.fromkeys((*features.meta_exclude, *cfg.meta_exclude)))  # the feature set's, then --meta-exclude
    if exclude:
        kwargs["meta_inputs"] = _meta_inputs(features, dataset.metadata, exclude)
    model = PicoModel(**kwargs)
    if lib_net is not None:
        model.library.load_state_dict(lib_net.state_dict())
    return TrainedModel.for_dataset(
        "pico", model, kwargs, cfg, dataset, train_idx, model.primitive_names, features, state_norm, action_norm
    )


def _slot_range(cfg: PicoConfig, features, primitive_names: list[str], dataset_names: list[str]) -> list[int] | None:
    """The slot field's range for a 'slots' metacontroller (None for 'flat'); checks slot k <-> primitive k."""
    aligned = primitive_names == list(dataset_names)
    arch = cfg.metacontroller or ("slots" if features.slots is not None and aligned else "flat")
    if arch == "flat":
        return None
    if features.slots is None:
        raise ValueError(f"--metacontroller slots needs a feature set with a slot field; {features.name!r} has none (use the env's 'paper' set)")
    if not aligned:
        raise ValueError(
            f"--metacontroller slots pairs slot k with the dataset's primitive k {list(dataset_names)}, but this model's primitives are "
            f"{primitive_names} (gap discovery reorders them): use --metacontroller flat"
        )
    return list(features.slot_range)


def _meta_inputs(features, metadata, exclude: Sequence[str]) -> list[int]:
    """Indices of the feature vector the metacontroller reads: all but the observation fields ``exclude``."""
    drop = set(feature_field_indices(features, metadata, exclude))
    keep = [i for i in range(features.size) if i not in drop]
    if not keep:
        raise ValueError(f"--meta-exclude {list(exclude)} hides every feature from the metacontroller")
    return keep


#: steps per minibatch of the gap-primitive refit: library pretraining's default
REFIT_BATCH_STEPS = PretrainConfig.batch_size


def refit_gap_primitives(trained: TrainedModel, cfg: PicoConfig, train, val) -> dict[str, Any]:
    """Retrain ``trained``'s gap primitives on the steps its metacontroller assigns them (``argmax lambda``).

    ``train`` / ``val`` are normalized :class:`~trainers.data.SequenceData`; their
    ground-truth labels are not used. The metacontroller and the library stay
    fixed. This is the M-step of hard EM on the discovered segmentation, and it
    gives a discovered primitive the same per-step BC training a pretrained one
    had. Returns the steps used per gap primitive and the refit's history.
    """
    from trainers.evaluation import predict_sequences
    from trainers.training import train_loop

    model: PicoModel = trained.model
    L = model.library.num

    def assigned(data):
        preds = predict_sequences(model, data, cfg.eval_batch_size)
        k = torch.from_numpy(np.concatenate([p["lam"].argmax(-1) for p in preds]))
        sel = k >= L
        S, A = (torch.from_numpy(np.concatenate(x)) for x in (data.states, data.actions))
        return S[sel], A[sel], k[sel] - L

    S, A, Y = assigned(train)
    counts = {n: int((Y == j).sum()) for j, n in enumerate(model.gap_names)}
    if model.gap.num == 0 or len(Y) == 0:
        return {"skipped": "no gap primitive has steps assigned", "assigned_steps": counts}
    Sv, Av, Yv = assigned(val)
    if len(Yv) == 0:
        Sv, Av, Yv = S, A, Y
    grads = {p: p.requires_grad for p in model.parameters()}
    for p in model.parameters():
        p.requires_grad_(False)
    model.gap.requires_grad_(True)
    refit_cfg = dataclasses.replace(cfg, epochs=cfg.refit_epochs, patience=min(cfg.patience, 8))
    try:
        summary = train_loop(
            trained,
            refit_cfg,
            None,
            lambda rng: step_batches(S, A, Y, REFIT_BATCH_STEPS, rng),
            lambda batch, state: (balanced_primitive_mse(model.gap, batch.states, batch.actions, batch.labels), None),
            lambda: {"val_mse": float(balanced_primitive_mse(model.gap, Sv, Av, Yv))},
            desc=f"refit s{cfg.seed}",
        )
    finally:
        for p, g in grads.items():
            p.requires_grad_(g)
    return {"assigned_steps": counts, **summary}


def fit_pico(cfg: PicoConfig, dataset: datasets.DemoDataset | None = None) -> tuple[TrainedModel, dict[str, Any]]:
    """Train PICO per ``cfg`` (then the gap-primitive refit if ``cfg.refit_epochs``); returns the best model and a summary with the test-split metrics."""
    from trainers.training import fit_sequence_model, seed_everything

    dataset = dataset if dataset is not None else datasets.load(cfg.data)
    seed_everything(cfg.seed, cfg.threads)
    splits = make_splits(dataset, cfg.split_seed)
    trained = build_pico(cfg, dataset, splits["train"])
    refit = None
    if cfg.refit_epochs > 0 and trained.model.gap.num > 0:
        refit = lambda train, val: refit_gap_primitives(trained, cfg, train, val)  # noqa: E731
    return fit_sequence_model(cfg, dataset, trained, splits, desc=f"pico s{cfg.seed}", after_training=refit)
