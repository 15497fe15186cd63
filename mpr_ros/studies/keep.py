"""The Keep study: Algorithm 1 with PPO against pullers, sliced-Wasserstein d2 (the run loop:
mpr_ros.studies.run).

Each iteration collects ``num_envs`` episodes at once (64, the paper's collection; one training opponent drawn
per episode), stores them in phi's buffer B, makes the PPO updates on them, then phi's updates on batches from
B. d2 is the sliced Wasserstein distance between the sets of (a, a_o) samples of ``num_sample`` episodes per
training opponent, with a uniformly random ego (NoRS) or the current stochastic ego (MPR-RS). The projections
are drawn once per run, so every pair and every re-estimate is measured along the same directions.

Tests: ``test_episodes`` episodes with the policy's mean action, each against a new random opponent from the
paper's test ranges (or the one fixed ``test_opponent``).
"""
from __future__ import annotations

import functools

import numpy as np

from mpr_ros.buffer import EpisodeBuffer
from mpr_ros.distance import random_projections, sw_d2_matrix
from mpr_ros.envs import env_spec, keep
from mpr_ros.fit import sample_scale
from mpr_ros.learners.ppo import PPO
from mpr_ros.studies import run
from mpr_ros.studies.run import Rollout, Trajectories

SAMPLE_DIM = 2 * keep.ACTION_DIM


def _span(values, drawn_from: tuple[float, float]) -> tuple[float, float]:
    return min(*values, drawn_from[0]), max(*values, drawn_from[1])


_PAPER_OPPONENTS = (*keep.TRAIN_OPPONENTS, *keep.UNSEEN_OPPONENTS)
ORACLE_DISTANCE_RANGE = _span([o[1] for o in _PAPER_OPPONENTS], keep.TEST_DISTANCE_RANGE)
"""The target distances that ppo+oracle's told vector maps onto [0, 1]: those of the paper's opponents,
training, unseen and test ranges together ([0, 2])."""
ORACLE_FORCE_RANGE = _span([o[2] for o in _PAPER_OPPONENTS], keep.TEST_FORCE_RANGE)
"""The pulls that ppo+oracle's told vector maps onto [0, 1], likewise ([0.2, 1.7])."""
TOLD_LABELS = ("sin_angle", "cos_angle", "distance_scaled", "force_scaled")


def told_pullers(opponents: np.ndarray) -> np.ndarray:
    """ppo+oracle's told vector (N, 4) of pullers (N, 3) (angle in degrees, distance, force): the angle as
    its sine and cosine (no seam at +-180), distance and force mapped linearly from ORACLE_DISTANCE_RANGE and
    ORACLE_FORCE_RANGE onto [0, 1] (a puller outside the paper's ranges is told outside [0, 1], not
    clipped)."""
    o = np.asarray(opponents, np.float64).reshape(-1, 3)
    rad = np.radians(o[:, 0])
    (d_lo, d_hi), (f_lo, f_hi) = ORACLE_DISTANCE_RANGE, ORACLE_FORCE_RANGE
    return np.stack([np.sin(rad), np.cos(rad), (o[:, 1] - d_lo) / (d_hi - d_lo),
                     (o[:, 2] - f_lo) / (f_hi - f_lo)], axis=1).astype(np.float32)


def rollout(env: keep.KeepBatch, learner: PPO | None, opponents: np.ndarray, labels: np.ndarray,
            rng: np.random.Generator, deterministic: bool = False) -> Rollout:
    """One episode in each env against opponents (N, 3); learner None plays a uniformly random ego."""
    n, horizon = env.num_envs, env.config.episode_length
    bound = env.config.max_force
    played = Trajectories(n, horizon, keep.OBS_DIM, (keep.ACTION_DIM,), np.float32)
    raw = np.empty((n, horizon, keep.ACTION_DIM), np.float32)
    told = told_pullers(opponents)
    obs = env.reset()
    for t in range(horizon + 1):
        z = played.observe(learner, obs, t, told=told)
        if t == horizon:
            if learner is not None:
                played.values[:, t] = learner.bootstrap_value(obs, z)
            break
        if learner is None:
            played.actions[:, t] = rng.uniform(-bound, bound, (n, keep.ACTION_DIM))
        else:
            (played.actions[:, t], raw[:, t], played.logprobs[:, t],
             played.values[:, t]) = learner.act(obs, z, deterministic)
        played.opponent_actions[:, t] = keep.puller_force(obs, opponents)
        obs, played.rewards[:, t], _ = env.step(played.actions[:, t], played.opponent_actions[:, t])
    return Rollout(played.episodes(labels), played.z, None if learner is None else played.collection(raw))


def estimate_samples(env: keep.KeepBatch, learner: PPO | None, train: np.ndarray, num_sample: int,
                     rng: np.random.Generator) -> np.ndarray:
    """(a, a_o) samples (K, num_sample * T, 4) from num_sample episodes per training opponent (``env`` holds
    K * num_sample envs). The ego is uniformly random (learner None) or the current stochastic policy
    (MPR-RS: "fixing its own policy and exploration")."""
    labels = run.sample_labels(len(train), num_sample)
    out = rollout(env, learner, train[labels], labels, rng).episodes
    pairs = np.concatenate([out.actions, out.opponent_actions], axis=2)  # (K * num_sample, T, 4)
    return pairs.reshape(len(train), -1, SAMPLE_DIM)


def draw_test_opponents(cfg, n: int, rng: np.random.Generator) -> np.ndarray:
    if cfg.test_opponent is None:
        return keep.sample_test_opponents(n, rng)
    return np.tile(np.asarray(cfg.test_opponent, dtype=np.float64), (n, 1))


class KeepRun(run.EnvRun):
    """Keep's parts of one run: six random streams (main, train, test and sampling envs, sampling, test
    opponents) and the run's projections."""

    def __init__(self, cfg, method, seed: int):
        self.cfg, self.seed = cfg, seed
        seeds = np.random.SeedSequence(seed).spawn(6)
        self.rng = np.random.default_rng(seeds[0])
        self.train_env = keep.KeepBatch(cfg.num_envs, seed=int(seeds[1].generate_state(1)[0]))
        self.test_env = keep.KeepBatch(cfg.test_episodes, seed=int(seeds[2].generate_state(1)[0]))
        self.train = keep.check_opponents(cfg.train_opponents)
        self.k = len(self.train)
        self.sample_env = keep.KeepBatch(self.k * cfg.num_sample, seed=int(seeds[3].generate_state(1)[0]))
        self.sample_rng = np.random.default_rng(seeds[4])
        self.test_rng = np.random.default_rng(seeds[5])
        self.projections = random_projections(SAMPLE_DIM, cfg.num_projections, np.random.default_rng(seed))
        self.scale = sample_scale(env_spec(cfg.env))
        horizon = self.train_env.config.episode_length
        self.told_labels = TOLD_LABELS if method.oracle else ()
        self.learner = PPO(keep.OBS_DIM, keep.ACTION_DIM, keep.ACTION_DIM, self.train_env.config.max_force,
                           method, cfg.ppo, len(self.told_labels))
        self.buffer = EpisodeBuffer(cfg.ppo.buffer_episodes, horizon, keep.OBS_DIM, np.float32, np.float32,
                                    (keep.ACTION_DIM,), (keep.ACTION_DIM,))
        self.steps_per_iteration = cfg.num_envs * horizon
        self.opponent_labels = [keep.Puller.of(t).label for t in self.train]

    def estimate_d2(self, learner) -> np.ndarray:
        samples = estimate_samples(self.sample_env, learner, self.train, self.cfg.num_sample, self.sample_rng)
        return sw_d2_matrix(samples, self.projections, self.scale)

    def iterate(self, step: int, d2: np.ndarray) -> dict:
        labels = self.rng.integers(0, self.k, self.cfg.num_envs)
        played = rollout(self.train_env, self.learner, self.train[labels], labels, self.rng)
        self.buffer.add(played.episodes)
        return {"train_return": float(played.returns.mean()),
                **self.learner.update(played.collection, self.rng),
                **self.learner.update_encoder(self.buffer, d2, self.rng)}

    def test(self) -> tuple[float, dict]:
        n = self.cfg.test_episodes
        opponents = draw_test_opponents(self.cfg, n, self.test_rng)
        played = rollout(self.test_env, self.learner, opponents, np.full(n, -1), self.rng, True)
        return float(played.returns.mean()), {}

    def representations(self) -> tuple[dict, list]:
        """The average representation of each of ``mds_episodes`` episodes (greedy ego) against every training
        and unseen opponent (Appendix, Keep: "each point represents the average representation over one
        episode"): z_mds (M, mds_episodes, D) and mds_opponents (M, 3), training opponents first."""
        cfg = self.cfg
        opponents = keep.check_opponents((*cfg.train_opponents, *cfg.unseen_opponents))
        e = cfg.mds_episodes
        env = keep.KeepBatch(len(opponents) * e, seed=self.seed)
        labels = run.sample_labels(len(opponents), e)
        played = rollout(env, self.learner, opponents[labels], labels, np.random.default_rng(self.seed), True)
        z_mds = played.z.mean(axis=1).reshape(len(opponents), e, -1)
        return dict(z_mds=z_mds, mds_opponents=opponents), z_mds[:self.k].mean(axis=1).tolist()

    def metadata(self) -> dict:
        return {"ppo": self.cfg.ppo.to_dict(), "obs_labels": list(keep.EGO_OBS_LABELS),
                "action_labels": list(keep.ACTION_LABELS), "action_bound": self.train_env.config.max_force}


train_run = functools.partial(run.train_run, KeepRun)
"""Keep's one run, train_run(cfg, method_name, seed, out, progress=None) -> result (its description's)."""
