"""PPO conditioned on phi(h): a Gaussian policy for continuous actions (paper, Keep; Appendix C) or a
categorical one for discrete actions (1v1 Football; Appendix D).

Read top to bottom: hyperparameters, the policy and value networks, then the learner (acting, one PPO
update after each collection, and phi's updates). The studies (mpr_ros/studies/run.py) run the loop of
Algorithm 1 around it.

A collection is the episodes played between updates (the study's ``num_envs``, 64 in the paper). PPO is
on-policy, so there are two buffers (paper): the episodes of the latest collection train the
policy and value networks and are then dropped; an episode buffer B keeps recent episodes for phi. The
policy and value losses never reach phi: the representation each step acted on is stored with the
collection and fed back unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from mpr_ros.buffer import EpisodeBuffer
from mpr_ros.encoder import PhiGRU
from mpr_ros.methods import Method
from mpr_ros.representation import PhiConfig, StoredFlat, representation_loss


@dataclass(frozen=True)
class PPOConfig(StoredFlat):
    """PPO hyperparameters and phi's; paper values where the paper gives them (Appendix C)."""

    learning_rate: float = 3e-4
    """Adam step size of the policy and value networks (paper)."""
    update_iterations: int = 80
    """PPO minibatch updates after each collection (paper)."""
    minibatch_size: int = 1024
    """Transitions per PPO update, drawn from the collection (paper)."""
    encoder_updates: int = 15
    """phi updates after each collection (paper)."""
    encoder_batch_size: int = 20
    """Episodes per phi update, drawn from the episode buffer (paper)."""
    gamma: float = 0.99
    """Discount factor (paper)."""
    gae_lambda: float = 0.95
    """GAE lambda (paper)."""
    hidden_sizes: tuple[int, int, int] = (32, 64, 32)
    """Units of the 3 tanh layers of the policy and value networks (paper)."""
    clip_coef: float = 0.2
    """PPO's clipping of the probability ratio (Schulman et al.; CleanRL)."""
    target_kl: float | None = 0.015
    """Stop the policy's updates of a collection once the approximate KL to the collecting policy exceeds
    this (Spinning Up's PPO, whose 80 updates per collection the paper's match); the value network still
    makes all of them. None: never stop."""
    max_grad_norm: float = 0.5
    """Gradient norm clip of each network (CleanRL)."""
    initial_log_std: float = 0.0
    """Initial log standard deviation of the Gaussian policy, state-independent (CleanRL)."""
    entropy_coef: float = 0.0
    """Weight of the policy's entropy bonus (not in the paper; CleanRL uses 0 for continuous control and
    0.01 for discrete actions)."""
    buffer_episodes: int = 1280
    """Capacity of phi's episode buffer B (not in the paper): the last 20 collections."""
    phi: PhiConfig = field(default_factory=lambda: PhiConfig(hidden_size=32, learning_rate=3e-4))
    """phi's: a GRU of 32 units, a 32-d representation, Adam step size 3e-4 (paper). encoder_updates,
    encoder_batch_size and buffer_episodes stay PPO's: how often phi trains, and on which episodes, follows
    PPO's collections."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden_sizes", tuple(self.hidden_sizes))


def _layer(n_in: int, n_out: int, std: float = np.sqrt(2)) -> nn.Linear:
    # CleanRL's orthogonal initialisation: small last layers start the policy near its mean.
    layer = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, 0.0)
    return layer


class Network(nn.Module):
    """3 fully connected tanh layers (32, 64, 32) and an output layer; the representation joins the first
    layer's output (Appendix C). The policy and value networks are two of these."""

    def __init__(self, obs_dim: int, out_dim: int, hidden_sizes: tuple[int, int, int], embedding_dim: int,
                 out_std: float):
        super().__init__()
        h1, h2, h3 = hidden_sizes
        self.embedding_dim = embedding_dim
        self.fc1 = _layer(obs_dim, h1)
        self.body = nn.Sequential(_layer(h1 + embedding_dim, h2), nn.Tanh(), _layer(h2, h3), nn.Tanh(),
                                  _layer(h3, out_dim, out_std))

    def forward(self, obs: torch.Tensor, z: torch.Tensor | None) -> torch.Tensor:
        x = torch.tanh(self.fc1(obs))
        if self.embedding_dim:
            x = torch.cat([x, z], dim=-1)
        return self.body(x)


def gae(rewards: np.ndarray, values: np.ndarray, gamma: float, lam: float) -> np.ndarray:
    """GAE advantages (B, T) from rewards (B, T) and values (B, T+1). Episodes end by time limit only, so
    the last step bootstraps from values[:, T], V of the final observation."""
    adv = np.zeros_like(rewards)
    running = np.zeros(rewards.shape[0], np.float32)
    for t in reversed(range(rewards.shape[1])):
        delta = rewards[:, t] + gamma * values[:, t + 1] - values[:, t]
        running = delta + gamma * lam * running
        adv[:, t] = running
    return adv


@dataclass
class Collection:
    """One collection of episodes as PPO needs it: (B, T+1, ...) observations and representations (an
    oracle's: its told vectors), (B, T) rewards, log-probabilities and values; the actions as sampled:
    (B, T, action_dim) unclipped Gaussian samples, or (B, T) action indices."""

    obs: np.ndarray
    z: np.ndarray | None
    raw_actions: np.ndarray
    logprobs: np.ndarray
    values: np.ndarray
    """(B, T+1): the last is V of the final observation, the bootstrap of a time-limit end."""
    rewards: np.ndarray


class PPO:
    """The ego learner: policy and value networks, and phi when the method has one.

    ``action_bound`` set: continuous actions, ``action_dim`` forces in [-bound, bound] (Gaussian policy).
    ``action_bound`` None: discrete actions, ``action_dim`` of them (categorical policy). PPO+ActPred's
    head likewise regresses continuous opponent actions or classifies ``opponent_action_dim`` discrete
    ones, as the buffer's opponent actions are float or int. An oracle method (mpr_ros.methods) has no
    phi; its networks take a ``told_dim``-d vector in z's place, passed to ``act`` and carried in the
    Collection's ``z``.
    """

    def __init__(self, obs_dim: int, action_dim: int, opponent_action_dim: int, action_bound: float | None,
                 method: Method, config: PPOConfig = PPOConfig(), told_dim: int = 0):
        if method.learner != "ppo":
            raise ValueError(f"method {method.name!r} is for the {method.learner} learner, not ppo")
        self.method = method
        self.config = config
        self.discrete = action_bound is None
        self.action_bound = None if self.discrete else float(action_bound)
        embedding_dim = method.z_dim(config.phi.embedding_dim, told_dim)
        self.policy = Network(obs_dim, action_dim, config.hidden_sizes, embedding_dim, 0.01)
        self.log_std = None if self.discrete else nn.Parameter(torch.full((action_dim,),
                                                                          config.initial_log_std))
        self.value = Network(obs_dim, 1, config.hidden_sizes, embedding_dim, 1.0)
        self.policy_params = [*self.policy.parameters(), *([] if self.discrete else [self.log_std])]
        self.policy_optimizer = torch.optim.Adam(self.policy_params, lr=config.learning_rate)
        self.value_optimizer = torch.optim.Adam(self.value.parameters(), lr=config.learning_rate)
        self.phi: PhiGRU | None = None
        if method.representation:
            self.phi = PhiGRU(obs_dim, config.phi.hidden_size, config.phi.embedding_dim,
                              opponent_action_dim if method.representation == "action" else None)
            self.phi_optimizer = torch.optim.Adam(self.phi.parameters(), lr=config.phi.learning_rate)

    @torch.no_grad()
    def encode_step(self, obs: np.ndarray, state):
        """One step of phi on a batch of observations (N, obs_dim); (None, None) without phi."""
        if self.phi is None:
            return None, None
        return self.phi.step(torch.as_tensor(obs, dtype=torch.float32), state)

    def _distribution(self, obs: torch.Tensor, z: torch.Tensor | None) -> torch.distributions.Distribution:
        if self.discrete:
            return torch.distributions.Categorical(logits=self.policy(obs, z))
        return torch.distributions.Normal(self.policy(obs, z), self.log_std.exp())

    def _log_prob(self, dist: torch.distributions.Distribution, raw: torch.Tensor) -> torch.Tensor:
        logprob = dist.log_prob(raw)
        return logprob if self.discrete else logprob.sum(-1)

    @torch.no_grad()
    def act(self, obs: np.ndarray, z: torch.Tensor | None, deterministic: bool = False
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(action for the env, action as sampled, its log-probability, V) for (N, obs_dim).

        Continuous: the env gets the force clipped to the action box; PPO's ratio uses the unclipped
        sample's log-probability (CleanRL); deterministic acting (tests) takes the policy's mean.
        Discrete: the action index twice; deterministic acting takes the most probable action.
        """
        obs_t = torch.as_tensor(obs, dtype=torch.float32)
        dist = self._distribution(obs_t, z)
        if self.discrete:
            raw = dist.probs.argmax(-1) if deterministic else dist.sample()
        else:
            raw = dist.mean if deterministic else dist.sample()
        logprob = self._log_prob(dist, raw)
        value = self.value(obs_t, z).squeeze(-1)
        action = raw if self.discrete else raw.clamp(-self.action_bound, self.action_bound)
        return action.numpy(), raw.numpy(), logprob.numpy(), value.numpy()

    @torch.no_grad()
    def bootstrap_value(self, obs: np.ndarray, z: torch.Tensor | None) -> np.ndarray:
        return self.value(torch.as_tensor(obs, dtype=torch.float32), z).squeeze(-1).numpy()

    def advantages(self, c: Collection) -> tuple[np.ndarray, np.ndarray]:
        """GAE(gamma, lambda) advantages and value targets (B, T)."""
        adv = gae(c.rewards, c.values, self.config.gamma, self.config.gae_lambda)
        return adv, adv + c.values[:, :-1]

    def update(self, c: Collection, rng: np.random.Generator) -> dict:
        """update_iterations PPO minibatch updates on one collection. Returns named scalars."""
        cfg = self.config
        adv, returns = self.advantages(c)
        n, horizon = c.rewards.shape
        flat = lambda a: torch.as_tensor(a.reshape(n * horizon, *a.shape[2:]))  # noqa: E731
        obs, raw, old_logprob = flat(c.obs[:, :-1]), flat(c.raw_actions), flat(c.logprobs)
        adv_t, ret_t = flat(adv), flat(returns)
        z = flat(c.z[:, :-1]) if c.z is not None else None
        size = min(cfg.minibatch_size, n * horizon)
        policy_updates, kl = 0, 0.0
        stop_policy = False
        for _ in range(cfg.update_iterations):
            mb = torch.as_tensor(rng.choice(n * horizon, size, replace=False))
            z_mb = z[mb] if z is not None else None
            if not stop_policy:
                dist = self._distribution(obs[mb], z_mb)
                log_ratio = self._log_prob(dist, raw[mb]) - old_logprob[mb]
                ratio = log_ratio.exp()
                kl = float(((ratio - 1) - log_ratio).mean().detach())  # the low-variance estimator (CleanRL)
                if cfg.target_kl is not None and kl > cfg.target_kl:
                    stop_policy = True
                else:
                    a = adv_t[mb]
                    a = (a - a.mean()) / (a.std() + 1e-8)
                    pg_loss = torch.max(-a * ratio,
                                        -a * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()
                    if cfg.entropy_coef:
                        pg_loss = pg_loss - cfg.entropy_coef * dist.entropy().mean()
                    self.policy_optimizer.zero_grad()
                    pg_loss.backward()
                    nn.utils.clip_grad_norm_(self.policy_params, cfg.max_grad_norm)
                    self.policy_optimizer.step()
                    policy_updates += 1
            v_loss = 0.5 * ((self.value(obs[mb], z_mb).squeeze(-1) - ret_t[mb]) ** 2).mean()
            self.value_optimizer.zero_grad()
            v_loss.backward()
            nn.utils.clip_grad_norm_(self.value.parameters(), cfg.max_grad_norm)
            self.value_optimizer.step()
        logs = {"losses/value": v_loss.item(), "losses/approx_kl": kl,
                "charts/policy_updates": policy_updates}
        if self.discrete:
            with torch.no_grad():
                logs["charts/entropy"] = self._distribution(obs[mb], z_mb).entropy().mean().item()
        else:
            logs["charts/action_std"] = self.log_std.exp().mean().item()
        return logs

    def update_encoder(self, buffer: EpisodeBuffer, d2: np.ndarray | None, rng: np.random.Generator) -> dict:
        """encoder_updates steps of phi on batches of encoder_batch_size buffered episodes."""
        if self.phi is None:
            return {}
        cfg = self.config
        total = 0.0
        for _ in range(cfg.encoder_updates):
            batch = buffer.get(buffer.sample_indices(cfg.encoder_batch_size, rng))
            z, _ = self.phi(torch.as_tensor(batch.obs))
            loss = representation_loss(self.method.representation, self.phi, z, batch, d2, rng,
                                       cfg.phi.triplet_margin)
            self.phi_optimizer.zero_grad()
            loss.backward()
            self.phi_optimizer.step()
            total += loss.item()
        return {f"losses/{self.method.representation}": total / cfg.encoder_updates}

    def state_dict(self) -> dict[str, torch.Tensor]:
        """All weights, flat, under 'policy.', 'value.', 'log_std' (continuous) and 'phi.'
        (safetensors-ready)."""
        tensors = {f"policy.{k}": v for k, v in self.policy.state_dict().items()}
        tensors.update({f"value.{k}": v for k, v in self.value.state_dict().items()})
        if not self.discrete:
            tensors["log_std"] = self.log_std.detach()
        if self.phi is not None:
            tensors.update({f"phi.{k}": v for k, v in self.phi.state_dict().items()})
        return tensors

    def load_state_dict(self, tensors: dict[str, torch.Tensor]) -> None:
        self.policy.load_state_dict({k[7:]: v for k, v in tensors.items() if k.startswith("policy.")})
        self.value.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("value.")})
        if not self.discrete:
            with torch.no_grad():
                self.log_std.copy_(tensors["log_std"])
        if self.phi is not None:
            self.phi.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("phi.")})


class Actor:
    """The PPO ego for one observation at a time, as agent_node and its in-process reference act: the
    policy's mean force clipped to the action bound, or its most probable action (what the studies'
    tests play)."""

    def __init__(self, learner: PPO):
        self.learner = learner

    def act(self, obs: np.ndarray, z: np.ndarray | None, epsilon: float, rng: np.random.Generator
            ) -> np.ndarray | int:
        """Force (action_dim,) float64, or an action index. epsilon and rng are unused: a deterministic
        policy (dqn.Actor's signature, so the nodes call either alike)."""
        zt = None if z is None else torch.as_tensor(np.asarray(z, np.float32).reshape(1, -1))
        action = self.learner.act(np.asarray(obs, np.float32).reshape(1, -1), zt, deterministic=True)[0]
        return int(action[0]) if self.learner.discrete else action[0].astype(np.float64)
