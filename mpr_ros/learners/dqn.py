"""DQN conditioned on the policy representation phi(h) (paper, Push; Appendix B).

Read top to bottom: hyperparameters, the Q-network, then the learner (acting and one update).
The studies (mpr_ros/studies/run.py) run the loop of Algorithm 1 around it.

The RL loss never reaches phi, except for DPIQN, where training phi with it is the method.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mpr_ros.buffer import EpisodeBuffer
from mpr_ros.encoder import Phi
from mpr_ros.methods import Method
from mpr_ros.representation import PhiConfig, StoredFlat, representation_loss


Z_INPUTS = ("raw", "layernorm")
LAYERNORM_EPS = 1e-5
"""torch's LayerNorm default; QStepper uses the same."""


@dataclass(frozen=True)
class DQNConfig(StoredFlat):
    """DQN hyperparameters and phi's; paper values where the paper gives them."""

    learning_rate: float = 1e-3
    """Adam step size of the Q-network (paper)."""
    batch_size: int = 64
    """Episodes per update, shared by the Q-network and phi (paper)."""
    gamma: float = 0.99
    """Discount factor (paper)."""
    hidden_size: int = 128
    """Units of each of the Q-network's 4 fully connected layers (paper)."""
    buffer_episodes: int = 2000
    """Episode buffer capacity (not in the paper; 50k transitions at Push's 25 steps)."""
    learning_starts: int = 2000
    """Env steps of pure collection before the first update."""
    train_frequency: int = 8
    """Env steps per update. CleanRL uses 10 on Atari; 8 makes the Push study cheaper than 4 without
    lowering plain DQN's test return."""
    target_network_frequency: int = 500
    """Env steps between copies of the Q-network into the target network (CleanRL)."""
    start_e: float = 1.0
    """Initial epsilon of epsilon-greedy."""
    end_e: float = 0.05
    """Final epsilon."""
    exploration_fraction: float = 0.5
    """Fraction of the run over which epsilon decays linearly."""
    phi: PhiConfig = field(default_factory=PhiConfig)
    """phi's: each of its 2 LSTM layers of 128 units, a 32-d representation, Adam step size 1e-3 (paper).
    phi trains on the Q-network's batch, one step per update."""
    z_input: str = "raw"
    """How phi's representation joins the Q-network: "raw" (paper), or "layernorm", a LayerNorm without
    learned affine over z's dimensions, so that the Q-network sees z at one scale whatever the scale of
    d2 that phi was fitted to (not in the paper). Methods without phi ignore it."""

    def __post_init__(self) -> None:
        if self.z_input not in Z_INPUTS:
            raise ValueError(f"z_input must be one of {', '.join(Z_INPUTS)}, got {self.z_input!r}")


class QNetwork(nn.Module):
    """4 fully connected layers of 128 with ReLU; the representation (or an oracle's told vector) joins
    after the first, normalised first when ``z_input`` is "layernorm"."""

    def __init__(self, obs_dim: int, num_actions: int, hidden_size: int, embedding_dim: int,
                 z_input: str = "raw"):
        super().__init__()
        self.embedding_dim = embedding_dim
        self.z_input = z_input
        self.fc1 = nn.Linear(obs_dim, hidden_size)
        self.body = nn.Sequential(
            nn.Linear(hidden_size + embedding_dim, hidden_size), nn.ReLU(),
            nn.Linear(hidden_size, hidden_size), nn.ReLU(),
            nn.Linear(hidden_size, num_actions),
        )

    def forward(self, obs: torch.Tensor, z: torch.Tensor | None) -> torch.Tensor:
        x = F.relu(self.fc1(obs))
        if self.embedding_dim:
            if self.z_input == "layernorm":
                z = F.layer_norm(z, (self.embedding_dim,), eps=LAYERNORM_EPS)
            x = torch.cat([x, z], dim=-1)
        return self.body(x)


class QStepper:
    """The Q-network for one observation at a time, in float32 numpy, with the weights of a trained QNetwork.

    As for PhiStepper: for a batch of one, torch spends most of a forward pass on dispatch, and agent_node
    pays it once per step of the lockstep. The graph and its in-process reference both act with this class;
    test/test_dqn.py holds it to QNetwork.forward.
    """

    def __init__(self, q: QNetwork):
        w = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in q.state_dict().items()}
        names = ["fc1", "body.0", "body.2", "body.4"]
        self._layers = [(w[f"{n}.weight"].T.copy(), w[f"{n}.bias"]) for n in names]
        self.embedding_dim = q.embedding_dim
        self.z_input = q.z_input

    def values(self, obs: np.ndarray, z: np.ndarray | None = None) -> np.ndarray:
        """Q-values (num_actions,) for one observation (obs_dim,) and its representation (embedding_dim,)."""
        (w1, b1), (w2, b2), (w3, b3), (w4, b4) = self._layers
        x = np.maximum(np.asarray(obs, np.float32) @ w1 + b1, 0.0)
        if self.embedding_dim:
            z = np.asarray(z, np.float32)
            if self.z_input == "layernorm":
                centred = z - z.mean()
                z = centred / np.sqrt(np.mean(centred * centred) + np.float32(LAYERNORM_EPS))
            x = np.concatenate((x, z))
        x = np.maximum(x @ w2 + b2, 0.0)
        x = np.maximum(x @ w3 + b3, 0.0)
        return x @ w4 + b4


class Actor:
    """The ego's epsilon-greedy choice for one observation and its representation (float32, as phi gave it),
    with the Q-network of the learner in numpy (QStepper)."""

    def __init__(self, learner: "DQN"):
        self.q = QStepper(learner.q)
        self.num_actions = learner.num_actions

    def act(self, obs: np.ndarray, z: np.ndarray | None, epsilon: float, rng: np.random.Generator) -> int:
        greedy = int(np.argmax(self.q.values(np.asarray(obs, np.float32).reshape(-1), z)))
        # the same two draws as DQN.act for a batch of one, so a seed gives the same actions either way
        explore = rng.random(1)[0] < epsilon
        random_action = int(rng.integers(0, self.num_actions, 1)[0])
        return random_action if explore else greedy


def linear_schedule(start_e: float, end_e: float, duration: float, t: int) -> float:
    slope = (end_e - start_e) / max(duration, 1.0)
    return max(slope * t + start_e, end_e)


class DQN:
    """The ego learner: Q-network, its target, and phi when the method has one.

    An oracle method (mpr_ros.methods) has no phi; its Q-network takes a ``told_dim``-d vector in z's place,
    which the caller passes to ``act`` and stores with the episodes (EpisodeBuffer's ``told``).
    """

    def __init__(self, obs_dim: int, num_actions: int, num_opponent_actions: int,
                 method: Method, config: DQNConfig = DQNConfig(), told_dim: int = 0):
        if method.learner != "dqn":
            raise ValueError(f"method {method.name!r} is for the {method.learner} learner, not dqn")
        self.method = method
        self.config = config
        self.num_actions = num_actions
        embedding_dim = method.z_dim(config.phi.embedding_dim, told_dim)
        z_input = config.z_input if method.representation else "raw"
        self.q = QNetwork(obs_dim, num_actions, config.hidden_size, embedding_dim, z_input)
        self.target_q = QNetwork(obs_dim, num_actions, config.hidden_size, embedding_dim, z_input)
        self.target_q.load_state_dict(self.q.state_dict())
        self.q_optimizer = torch.optim.Adam(self.q.parameters(), lr=config.learning_rate)
        self.phi: Phi | None = None
        if method.representation:
            self.phi = Phi(obs_dim, config.phi.hidden_size, 2, config.phi.embedding_dim,
                           num_opponent_actions if method.representation == "action" else None)
            self.phi_optimizer = torch.optim.Adam(self.phi.parameters(), lr=config.phi.learning_rate)

    @torch.no_grad()
    def encode_step(self, obs: np.ndarray, state):
        """One step of phi on a batch of observations (N, obs_dim); (None, None) without phi."""
        if self.phi is None:
            return None, None
        z, state = self.phi.step(torch.as_tensor(obs, dtype=torch.float32), state)
        return z, state

    @torch.no_grad()
    def act(self, obs: np.ndarray, z: torch.Tensor | None, epsilon: float,
            rng: np.random.Generator) -> np.ndarray:
        """Epsilon-greedy actions (N,) for observations (N, obs_dim) and representations (N, D)."""
        q = self.q(torch.as_tensor(obs, dtype=torch.float32), z)
        greedy = q.argmax(dim=-1).numpy()
        explore = rng.random(len(greedy)) < epsilon
        return np.where(explore, rng.integers(0, self.num_actions, len(greedy)), greedy)

    def update(self, buffer: EpisodeBuffer, d2: np.ndarray | None, rng: np.random.Generator) -> dict:
        """One gradient step of the Q-network and of phi on one shared batch of episodes.

        Each sampled episode gives the Q-network one transition at a uniformly drawn step, and phi
        its whole history. Episodes end by time limit only, so every target bootstraps.
        Returns named scalars for logging.
        """
        cfg = self.config
        idx = buffer.sample_indices(cfg.batch_size, rng)
        batch = buffer.get(idx)
        obs = torch.as_tensor(batch.obs)
        horizon = batch.actions.shape[1]
        t = torch.as_tensor(rng.integers(0, horizon, cfg.batch_size))
        rows = torch.arange(cfg.batch_size)
        logs = {}

        z = z_now = z_next = None
        rep_loss = torch.zeros(())
        if self.method.oracle:
            told = torch.as_tensor(batch.told)
            z_now, z_next = told[rows, t], told[rows, t + 1]
        if self.phi is not None:
            z, _ = self.phi(obs)
            z_now = z[rows, t] if self.method.rl_into_phi else z[rows, t].detach()
            z_next = z[rows, t + 1].detach()
            rep_loss = representation_loss(self.method.representation, self.phi, z, batch, d2, rng,
                                           cfg.phi.triplet_margin)
            logs[f"losses/{self.method.representation}"] = rep_loss.item()

        with torch.no_grad():
            next_q = self.target_q(obs[rows, t + 1], z_next).max(dim=-1).values
            target = torch.as_tensor(batch.rewards)[rows, t] + cfg.gamma * next_q
        q_taken = self.q(obs[rows, t], z_now).gather(
            1, torch.as_tensor(batch.actions)[rows, t].unsqueeze(1)).squeeze(1)
        q_loss = F.mse_loss(q_taken, target)
        logs["losses/td"] = q_loss.item()
        logs["losses/q_values"] = q_taken.mean().item()

        self.q_optimizer.zero_grad()
        if self.phi is not None:
            self.phi_optimizer.zero_grad()
        # One backward: with phi detached from the Q path, each loss reaches only its own network.
        (q_loss + rep_loss).backward()
        self.q_optimizer.step()
        if self.phi is not None:
            self.phi_optimizer.step()
        return logs

    def sync_target(self) -> None:
        self.target_q.load_state_dict(self.q.state_dict())

    def state_dict(self) -> dict[str, torch.Tensor]:
        """All weights, flat, under 'q.' and 'phi.' prefixes (safetensors-ready)."""
        tensors = {f"q.{k}": v for k, v in self.q.state_dict().items()}
        if self.phi is not None:
            tensors.update({f"phi.{k}": v for k, v in self.phi.state_dict().items()})
        return tensors

    def load_state_dict(self, tensors: dict[str, torch.Tensor]) -> None:
        self.q.load_state_dict({k[2:]: v for k, v in tensors.items() if k.startswith("q.")})
        self.target_q.load_state_dict(self.q.state_dict())
        if self.phi is not None:
            self.phi.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("phi.")})
