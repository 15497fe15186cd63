"""The Push study: Algorithm 1 with DQN against defenders, symmetric-KL d2 (the run loop:
mpr_ros.studies.run).

Each iteration plays one episode in each of ``num_envs`` envs (a defender drawn per env), stores them in the
buffer B, then makes one update of the Q-network and phi per ``train_frequency`` env steps collected. d2 is
the symmetric KL between the joint-action tables of ``num_sample`` episodes per training defender, with a
uniformly random ego (NoRS) or the current epsilon-greedy ego (MPR-RS). Tests: ``test_episodes`` greedy
episodes against the test defender.
"""
from __future__ import annotations

import functools

import numpy as np
import torch

from mpr_ros.buffer import EpisodeBuffer
from mpr_ros.distance import kl_d2_matrix
from mpr_ros.envs import push
from mpr_ros.learners.dqn import DQN, linear_schedule
from mpr_ros.studies import run
from mpr_ros.studies.run import Rollout, Trajectories


ORACLE_D_RANGE = (0.0, max(*push.TRAIN_THRESHOLDS, push.TEST_THRESHOLD))
"""The thresholds d that dqn+oracle's told vector maps onto [0, 1]: from d's least value to the largest of the
paper's training and test defenders (1.0)."""
TOLD_LABELS = ("d_scaled",)


def told_d(d: np.ndarray) -> np.ndarray:
    """dqn+oracle's told vector (N, 1) of defenders of thresholds d (N,): ORACLE_D_RANGE mapped linearly onto
    [0, 1], which on the paper's range is d itself (the test defender's 0.5 is told 0.5). A d beyond the
    range is told beyond [0, 1], not clipped, so that no two defenders are told alike."""
    lo, hi = ORACLE_D_RANGE
    return ((np.asarray(d, np.float64) - lo) / (hi - lo)).astype(np.float32).reshape(-1, 1)


def rollout(env: push.PushBatch, learner: DQN | None, d: np.ndarray, labels: np.ndarray,
            epsilon: float, rng: np.random.Generator) -> Rollout:
    """Play one episode in each env; learner None plays a uniformly random ego (the sampling policy)."""
    n, horizon = env.num_envs, env.config.episode_length
    played = Trajectories(n, horizon, push.OBS_DIM)
    told = told_d(d)
    obs, opp_obs = env.reset()
    for t in range(horizon + 1):
        z = played.observe(learner, obs, t, told=told)
        if t == horizon:
            break
        if learner is None:
            played.actions[:, t] = rng.integers(0, push.NUM_ACTIONS, n)
        else:
            played.actions[:, t] = learner.act(obs, z, epsilon, rng)
        played.opponent_actions[:, t] = push.defender_action(opp_obs, d)
        obs, opp_obs, played.rewards[:, t], _ = env.step(played.actions[:, t], played.opponent_actions[:, t])
    return Rollout(played.episodes(labels), played.z)


def estimate_tables(env: push.PushBatch, learner: DQN | None, train_d: np.ndarray,
                    num_sample: int, epsilon: float, rng: np.random.Generator) -> np.ndarray:
    """Joint-action tables (K, A, A_o) from num_sample episodes per training opponent (``env`` holds
    K * num_sample envs)."""
    labels = run.sample_labels(len(train_d), num_sample)
    out = rollout(env, learner, train_d[labels], labels, epsilon, rng).episodes
    return run.joint_action_tables(out, len(train_d), push.NUM_ACTIONS, push.NUM_ACTIONS)


@torch.no_grad()
def training_representations(learner: DQN, buffer: EpisodeBuffer, k: int, per_opponent: int
                             ) -> tuple[np.ndarray, np.ndarray]:
    """phi over the most recent buffered episodes of each training opponent: last 10 steps each."""
    recent = buffer.recent_indices()
    picks = []
    for label in range(k):
        of_label = recent[buffer.labels[recent] == label]
        picks.extend(of_label[-per_opponent:])
    picks = np.asarray(picks)
    z, _ = learner.phi(torch.as_tensor(buffer.obs[picks]))
    return z[:, -10:].numpy(), buffer.labels[picks]


class PushRun(run.EnvRun):
    """Push's parts of one run: five random streams (main, train, test and sampling envs, sampling)."""

    def __init__(self, cfg, method, seed: int):
        self.cfg, self.seed = cfg, seed
        seeds = np.random.SeedSequence(seed).spawn(5)
        self.rng = np.random.default_rng(seeds[0])
        self.env_config = push.PushConfig(defender_start=cfg.defender_start)
        self.train_env = push.PushBatch(cfg.num_envs, self.env_config,
                                        seed=int(seeds[1].generate_state(1)[0]))
        self.test_env = push.PushBatch(cfg.test_episodes, self.env_config,
                                       seed=int(seeds[2].generate_state(1)[0]))
        self.k = len(cfg.train_opponents)
        self.sample_env = push.PushBatch(self.k * cfg.num_sample, self.env_config,
                                         seed=int(seeds[3].generate_state(1)[0]))
        self.sample_rng = np.random.default_rng(seeds[4])
        self.train_d = np.asarray(cfg.train_opponents)
        self.told_labels = TOLD_LABELS if method.oracle else ()
        told_dim = len(self.told_labels)
        self.learner = DQN(push.OBS_DIM, push.NUM_ACTIONS, push.NUM_ACTIONS, method, cfg.dqn, told_dim)
        horizon = self.train_env.config.episode_length
        self.buffer = EpisodeBuffer(cfg.dqn.buffer_episodes, horizon, push.OBS_DIM, told_dim=told_dim)
        self.steps_per_iteration = cfg.num_envs * horizon
        self.opponent_labels = [push.Defender(d).label for d in self.train_d]
        self.exploration_steps = cfg.dqn.exploration_fraction * cfg.total_steps
        self.epsilon = 1.0
        self.next_target = cfg.dqn.target_network_frequency
        self.update_credit = 0.0

    def estimate_d2(self, learner) -> np.ndarray:
        tables = estimate_tables(self.sample_env, learner, self.train_d, self.cfg.num_sample, self.epsilon,
                                 self.sample_rng)
        if learner is None:
            self.initial_tables = tables
        return kl_d2_matrix(tables)

    def iterate(self, step: int, d2: np.ndarray) -> dict | None:
        cfg = self.cfg.dqn
        self.epsilon = linear_schedule(cfg.start_e, cfg.end_e, self.exploration_steps, step)
        labels = self.rng.integers(0, self.k, self.cfg.num_envs)
        played = rollout(self.train_env, self.learner, self.train_d[labels], labels, self.epsilon, self.rng)
        self.buffer.add(played.episodes)
        step += self.steps_per_iteration
        logs = None
        if step >= cfg.learning_starts:
            self.update_credit += self.steps_per_iteration / cfg.train_frequency
            while self.update_credit >= 1:
                logs = self.learner.update(self.buffer, d2, self.rng)
                self.update_credit -= 1
        while step >= self.next_target:
            self.learner.sync_target()
            self.next_target += cfg.target_network_frequency
        return logs

    def _greedy(self, env: push.PushBatch, n: int) -> Rollout:
        return rollout(env, self.learner, np.full(n, self.cfg.test_opponent), np.full(n, -1), 0.0, self.rng)

    def test(self) -> tuple[float, dict]:
        played = self._greedy(self.test_env, self.cfg.test_episodes)
        return float(played.returns.mean()), {"epsilon": self.epsilon}

    def representations(self) -> tuple[dict, list]:
        """The last 10 steps of the latest buffered episodes against each training opponent, and of greedy
        episodes against the test opponent."""
        e = self.cfg.mds_episodes
        z_train, z_labels = training_representations(self.learner, self.buffer, self.k, e)
        test = self._greedy(push.PushBatch(e, self.env_config, seed=self.seed), e)
        reference = [z_train[z_labels == i].reshape(-1, z_train.shape[-1]).mean(0).tolist()
                     for i in range(self.k)]
        return dict(z_train=z_train, z_train_labels=z_labels, z_test=test.z[:, -10:]), reference

    def metadata(self) -> dict:
        return {"dqn": self.cfg.dqn.to_dict(), "obs_labels": list(push.EGO_OBS_LABELS)}


train_run = functools.partial(run.train_run, PushRun)
"""Push's one run, train_run(cfg, method_name, seed, out, progress=None) -> result (its description's)."""
