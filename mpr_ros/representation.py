"""phi's settings and the losses that train it, once for every learner and for the fit (paper, Method).

One loss per method (``Method.representation``), dispatched by ``representation_loss``:
- 'metric' (MPR): (||phi(h^i) - phi(h^j)||_2 - d2(i, j))^2 over pairs of episodes (``metric_loss``).
- 'triplet' (Grover et al. 2018, the DQN+Triplet / PPO+Triplet baseline): ``triplet_loss`` on triplets drawn
  from the batch (``in_batch_triplets``).
- 'action' (DPIQN, PPO+ActPred): cross-entropy of the opponent's discrete action predicted from the
  representation (``action_prediction_loss``), or mean squared error of its continuous action
  (``action_regression_loss``), as the batch's opponent actions are integers or floats.

The learners apply every loss at every step of the episode, not only after the last observation, because
the ego acts on the representation of the history so far from the first step on (the fit may restrict it to
the last steps: FitConfig.loss_steps). The networks (``Phi``, ``PhiGRU``)
and their numpy steppers are in mpr_ros/encoder.py.

``PhiConfig`` is what belongs to phi whichever loop trains it: its sizes, its Adam step size and the triplet
margin. How often phi is updated and on which episodes (DQN: the Q-network's own batch, one update per
step; PPO: ``encoder_updates`` of ``encoder_batch_size`` from its buffer B; the fit: epochs) is the loop's,
and stays in DQNConfig, PPOConfig and FitConfig. Checkpoints and results folders store a learner's config
flat (``encoder_learning_rate``, ``encoder_hidden_size``, ``embedding_dim``, ``triplet_margin`` beside the
learner's own keys), the form every committed file has and every reader of metadata expects; ``StoredFlat``
gives those configs ``to_dict`` (that form) and ``from_dict`` (that form, or the nested one).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar, Mapping

import numpy as np
import torch
import torch.nn.functional as F

from mpr_ros.buffer import EpisodeBatch

# Keeps the gradient of the L2 distance finite when two representations coincide.
_NORM_EPS = 1e-8


@dataclass(frozen=True)
class PhiConfig:
    """phi's hyperparameters; the defaults are DQN's on Push (Appendix B)."""

    hidden_size: int = 128
    """Units of phi's recurrent layers: each of the LSTM's 2 (DQN), the GRU's 1 (PPO)."""
    embedding_dim: int = 32
    """Size of the policy representation (paper)."""
    learning_rate: float = 1e-3
    """Adam step size of phi (paper)."""
    triplet_margin: float = 1.0
    """Margin of the triplet loss (DQN+Triplet, PPO+Triplet)."""


class StoredFlat:
    """What a config holding a ``phi: PhiConfig`` field (DQNConfig, PPOConfig, FitConfig) stores: one flat
    dict, phi's fields under the names ``PHI_KEYS`` gives them, in place of the ``phi`` entry."""

    PHI_KEYS: ClassVar[Mapping[str, str]] = {"hidden_size": "encoder_hidden_size",
                                             "embedding_dim": "embedding_dim",
                                             "learning_rate": "encoder_learning_rate",
                                             "triplet_margin": "triplet_margin"}
    """PhiConfig's fields by their flat names (a learner's: its own hidden_size and learning_rate differ)."""

    def to_dict(self) -> dict:
        """The flat, JSON-ready form (checkpoint metadata, config.json)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "phi":
                out.update({self.PHI_KEYS[k]: v for k, v in dataclasses.asdict(value).items()})
            else:
                out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, d: Mapping):
        """From the flat form (to_dict's, every stored checkpoint's and config.json's) or the nested one
        ({..., "phi": {...}}); missing keys take the defaults, unknown ones raise TypeError."""
        d = dict(d)
        phi = dict(d.pop("phi", {}))
        for field_name, flat_name in cls.PHI_KEYS.items():
            if flat_name in d:
                phi[field_name] = d.pop(flat_name)
        default_phi = next(f for f in dataclasses.fields(cls) if f.name == "phi").default_factory()
        return cls(**d, phi=dataclasses.replace(default_phi, **phi))


# --- the losses ----------------------------------------------------------------------------------

def l2_distance(z_i: torch.Tensor, z_j: torch.Tensor) -> torch.Tensor:
    """||z_i - z_j||_2 over the last dimension."""
    return torch.sqrt(torch.sum((z_i - z_j) ** 2, dim=-1) + _NORM_EPS)


def metric_loss(z_i: torch.Tensor, z_j: torch.Tensor, d2: torch.Tensor) -> torch.Tensor:
    """MPR loss: mean of (||z_i - z_j||_2 - d2)^2.

    z_i, z_j: (B, T, D) representations of paired episodes; d2: (B,) target distance of each pair,
    the same at every step of the pair.
    """
    if d2.shape != z_i.shape[:1]:
        raise ValueError(f"d2 must hold one distance per pair, shape {tuple(z_i.shape[:1])}, "
                         f"got {tuple(d2.shape)}")
    return torch.mean((l2_distance(z_i, z_j) - d2.unsqueeze(-1)) ** 2)


def batch_metric_loss(z: torch.Tensor, labels: np.ndarray, d2: np.ndarray) -> torch.Tensor:
    """The metric loss of a batch of episodes (B, T, D) labelled by opponent (B,), each episode k paired
    with episode k+1: for a batch drawn i.i.d. uniformly, that gives uniform pairs at one pass of phi."""
    partner = np.roll(np.arange(len(labels)), 1)
    target = torch.as_tensor(d2[labels, labels[partner]], dtype=torch.float32)
    return metric_loss(z, z[partner], target)


def triplet_loss(anchor: torch.Tensor, positive: torch.Tensor, negative: torch.Tensor,
                 margin: float = 1.0) -> torch.Tensor:
    """Triplet margin loss: an anchor nearer to an episode of its own opponent than to another's."""
    d = anchor.shape[-1]
    return F.triplet_margin_loss(anchor.reshape(-1, d), positive.reshape(-1, d),
                                 negative.reshape(-1, d), margin=margin)


def in_batch_triplets(labels: np.ndarray, rng: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(anchor, positive, negative) indices into a batch of episodes labelled by opponent.

    Each episode whose opponent appears in another episode of the batch, and whose batch holds
    some other opponent, anchors one triplet: a positive of its own opponent, a negative of
    another. Drawing both from the batch keeps the cost at one pass of phi.
    """
    anchors, positives, negatives = [], [], []
    for k, label in enumerate(labels):
        same = np.flatnonzero(labels == label)
        same = same[same != k]
        other = np.flatnonzero(labels != label)
        if same.size and other.size:
            anchors.append(k)
            positives.append(rng.choice(same))
            negatives.append(rng.choice(other))
    return (np.asarray(anchors, np.int64), np.asarray(positives, np.int64),
            np.asarray(negatives, np.int64))


def action_prediction_loss(logits: torch.Tensor, opponent_actions: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of predicted opponent actions: logits (B, T, A_o), actions (B, T) int."""
    return F.cross_entropy(logits.reshape(-1, logits.shape[-1]), opponent_actions.reshape(-1))


def action_regression_loss(predicted: torch.Tensor, opponent_actions: torch.Tensor) -> torch.Tensor:
    """Mean squared error of predicted continuous opponent actions: both (B, T, action_dim)."""
    if predicted.shape != opponent_actions.shape:
        raise ValueError(f"predicted and true opponent actions differ in shape: {tuple(predicted.shape)} vs "
                         f"{tuple(opponent_actions.shape)}")
    return F.mse_loss(predicted, opponent_actions)


def representation_loss(kind: str, phi, z: torch.Tensor, batch: EpisodeBatch, d2: np.ndarray | None,
                        rng: np.random.Generator, triplet_margin: float) -> torch.Tensor:
    """The loss of method representation ``kind`` on phi's representations z (B, T+1, D) of a batch.

    A batch with no triplet (one opponent only) gives a zero that backward() accepts and that reaches no
    weight, so the update that follows changes nothing.
    """
    if kind == "metric":
        if d2 is None:
            raise ValueError("the MPR metric loss needs the d2 matrix")
        return batch_metric_loss(z, batch.labels, d2)
    if kind == "triplet":
        anchor, positive, negative = in_batch_triplets(batch.labels, rng)
        if anchor.size == 0:
            return torch.zeros((), requires_grad=True)
        return triplet_loss(z[anchor], z[positive], z[negative], triplet_margin)
    if kind == "action":
        # z after o_t predicts a_o at t: the opponent's action depends on o_t and on who it is
        predicted = phi.predict_opponent_action(z[:, :-1])
        if np.issubdtype(batch.opponent_actions.dtype, np.integer):
            return action_prediction_loss(predicted, torch.as_tensor(batch.opponent_actions))
        return action_regression_loss(predicted, torch.as_tensor(batch.opponent_actions))
    raise ValueError(f"unknown representation loss {kind!r}")
