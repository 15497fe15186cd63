"""The encoder phi (paper, Method and Appendix B).

phi reads the ego's own observation history h = (o_0, ..., o_t) and outputs a 32-d policy
representation of the opponent. It is run step by step while acting (one LSTM step per
observation) and over whole buffered episodes while training, giving one representation per
prefix of the history. The losses that train it, and its settings (PhiConfig), are in
mpr_ros/representation.py.

Two phi architectures, one per learner: ``Phi`` (2-layer LSTM, DQN on Push, Appendix B) and ``PhiGRU``
(1-layer GRU and a tanh layer, PPO on Keep, Appendix C).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn


class Phi(nn.Module):
    """2-layer LSTM (128 hidden) and a linear embedding to the representation (Appendix B)."""

    def __init__(self, obs_dim: int, hidden_size: int = 128, num_layers: int = 2,
                 embedding_dim: int = 32, num_opponent_actions: int | None = None):
        super().__init__()
        self.obs_dim = obs_dim
        self.embedding_dim = embedding_dim
        self.lstm = nn.LSTM(obs_dim, hidden_size, num_layers=num_layers, batch_first=True)
        self.embed = nn.Linear(hidden_size, embedding_dim)
        # DPIQN / ActPred predict the opponent's action from the representation.
        self.action_head = (nn.Linear(embedding_dim, num_opponent_actions)
                            if num_opponent_actions else None)

    def forward(self, obs: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None
                ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """obs (B, T, obs_dim) -> representations (B, T, embedding_dim) and the recurrent state."""
        out, state = self.lstm(obs, state)
        return self.embed(out), state

    def step(self, obs: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None
             ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """One observation per episode (B, obs_dim) -> representation (B, embedding_dim), new state."""
        z, state = self.forward(obs.unsqueeze(1), state)
        return z.squeeze(1), state

    def predict_opponent_action(self, z: torch.Tensor) -> torch.Tensor:
        """Logits of the opponent's action from representations (..., embedding_dim)."""
        if self.action_head is None:
            raise RuntimeError("this phi was built without num_opponent_actions: it has no action head")
        return self.action_head(z)


class PhiGRU(nn.Module):
    """1-layer GRU (32 hidden) and a fully connected layer of 32 with tanh (Appendix C, Keep).

    Same interface as Phi; the recurrent state is the GRU's hidden state (1, B, hidden_size).
    """

    def __init__(self, obs_dim: int, hidden_size: int = 32, embedding_dim: int = 32,
                 opponent_action_dim: int | None = None):
        super().__init__()
        self.obs_dim = obs_dim
        self.embedding_dim = embedding_dim
        self.gru = nn.GRU(obs_dim, hidden_size, num_layers=1, batch_first=True)
        self.embed = nn.Linear(hidden_size, embedding_dim)
        # PPO+ActPred predicts the opponent's action from the representation: regresses a continuous one
        # (Keep) or gives the logits of a discrete one (Football).
        self.action_head = nn.Linear(embedding_dim, opponent_action_dim) if opponent_action_dim else None

    def forward(self, obs: torch.Tensor, state: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, T, obs_dim) -> representations (B, T, embedding_dim) and the GRU state."""
        out, state = self.gru(obs, state)
        return torch.tanh(self.embed(out)), state

    def step(self, obs: torch.Tensor, state: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """One observation per episode (B, obs_dim) -> representation (B, embedding_dim), new state."""
        z, state = self.forward(obs.unsqueeze(1), state)
        return z.squeeze(1), state

    def predict_opponent_action(self, z: torch.Tensor) -> torch.Tensor:
        """The opponent's action (..., opponent_action_dim) predicted from representations (..., D)."""
        if self.action_head is None:
            raise RuntimeError("this phi was built without opponent_action_dim: it has no action head")
        return self.action_head(z)


class PhiStepper:
    """phi for one observation at a time, in float32 numpy, with the weights of a trained Phi.

    For a batch of one, torch spends most of an nn.LSTM call on dispatch; the same arithmetic in numpy
    takes a fraction of it, and encoder_node pays it once per message (bench/encoder_latency.py). The
    graph and its in-process reference both step with this class; test/test_encoder.py holds it to
    Phi.forward.
    """

    def __init__(self, phi: Phi):
        lstm = phi.lstm
        self.num_layers, self.hidden_size = lstm.num_layers, lstm.hidden_size
        self.embedding_dim = phi.embedding_dim
        weights = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in phi.state_dict().items()}
        # torch's gate order: input, forget, cell, output. [x, h] @ [W_ih; W_hh] is one matrix product
        # where torch makes two, and the two biases add up.
        self._w = [np.vstack([weights[f"lstm.weight_ih_l{k}"].T, weights[f"lstm.weight_hh_l{k}"].T])
                   for k in range(self.num_layers)]
        self._b = [weights[f"lstm.bias_ih_l{k}"] + weights[f"lstm.bias_hh_l{k}"]
                   for k in range(self.num_layers)]
        self._w_embed = weights["embed.weight"].T.copy()
        self._b_embed = weights["embed.bias"]

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        zeros = np.zeros((self.num_layers, self.hidden_size), np.float32)
        return zeros, zeros.copy()

    def step(self, obs: np.ndarray, state: tuple[np.ndarray, np.ndarray] | None = None
             ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """One observation (obs_dim,) -> representation (embedding_dim,) and the next state."""
        h_prev, c_prev = state if state is not None else self.initial_state()
        h_next, c_next = np.empty_like(h_prev), np.empty_like(c_prev)
        x = np.asarray(obs, np.float32)
        n = self.hidden_size
        for k in range(self.num_layers):
            gates = np.concatenate((x, h_prev[k])) @ self._w[k]
            gates += self._b[k]
            sig = _sigmoid(gates)  # the cell gate's slice is recomputed with tanh below
            c_next[k] = sig[n:2 * n] * c_prev[k] + sig[:n] * np.tanh(gates[2 * n:3 * n])
            h_next[k] = sig[3 * n:] * np.tanh(c_next[k])
            x = h_next[k]
        return x @ self._w_embed + self._b_embed, (h_next, c_next)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (np.tanh(0.5 * x) + 1.0)  # overflow-free form of 1 / (1 + exp(-x))


class PhiGRUStepper:
    """PhiGRU for one observation at a time, in float32 numpy (Keep's phi, as PhiStepper is Push's).

    test/test_simulation.py holds it to PhiGRU.forward.
    """

    def __init__(self, phi: PhiGRU):
        w = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in phi.state_dict().items()}
        self.hidden_size = phi.gru.hidden_size
        self.embedding_dim = phi.embedding_dim
        # torch's gate order: reset, update, new. The hidden part of the new gate is scaled by the reset
        # gate before it is added, so the input and hidden products stay apart.
        self._w_ih, self._b_ih = w["gru.weight_ih_l0"].T.copy(), w["gru.bias_ih_l0"]
        self._w_hh, self._b_hh = w["gru.weight_hh_l0"].T.copy(), w["gru.bias_hh_l0"]
        self._w_embed, self._b_embed = w["embed.weight"].T.copy(), w["embed.bias"]

    def initial_state(self) -> np.ndarray:
        return np.zeros(self.hidden_size, np.float32)

    def step(self, obs: np.ndarray, state: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One observation (obs_dim,) -> representation (embedding_dim,) and the next state."""
        h = state if state is not None else self.initial_state()
        n = self.hidden_size
        gi = np.asarray(obs, np.float32) @ self._w_ih + self._b_ih
        gh = h @ self._w_hh + self._b_hh
        r = _sigmoid(gi[:n] + gh[:n])
        u = _sigmoid(gi[n:2 * n] + gh[n:2 * n])
        new = np.tanh(gi[2 * n:] + r * gh[2 * n:])
        h_next = (1 - u) * new + u * h
        return np.tanh(h_next @ self._w_embed + self._b_embed), h_next


def make_stepper(phi: Phi | PhiGRU) -> PhiStepper | PhiGRUStepper:
    """The numpy one-step encoder for either phi."""
    return PhiGRUStepper(phi) if isinstance(phi, PhiGRU) else PhiStepper(phi)
