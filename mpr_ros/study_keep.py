"""The Keep study: Algorithm 1 with PPO, sliced-Wasserstein d2, and the test against random opponents.

Run through mpr_ros.study (``python -m mpr_ros.study --env keep ...``), which owns the command line, the
results folder, resuming and the plots; this module is one Keep run.

Batched Algorithm 1 with PPO: each iteration collects ``num_envs`` episodes at once (64, the paper's
collection; one training opponent drawn per episode), stores them in phi's buffer B, makes the PPO
updates on them, then phi's updates on batches from B. MPR's d2 is the sliced Wasserstein distance
between the sets of (a, a_o) samples of ``num_sample`` episodes per training opponent with a uniformly
random ego (NoRS); MPR-RS re-estimates it with the current (stochastic) ego every ``resample_every``
env steps. The projections are drawn once per run, so every pair and every re-estimate is measured
along the same directions.

Tests: every ``test_every`` env steps, ``test_episodes`` episodes with the policy's mean action, each
against a new random opponent from the paper's test ranges (or the one fixed ``test_opponent``).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mpr_ros import study
from mpr_ros.buffer import EpisodeBatch, EpisodeBuffer
from mpr_ros.checkpoint import atomic_write, save_checkpoint
from mpr_ros.distance import random_projections, sw_d2_matrix
from mpr_ros.envs import env_spec, keep, spec_dict
from mpr_ros.learners.ppo import PPO, Collection
from mpr_ros.methods import get_method

SAMPLE_DIM = 2 * keep.ACTION_DIM


def sample_scale(config: keep.KeepConfig = keep.KeepConfig()) -> np.ndarray:
    """Per-dimension scale of the (a, a_o) samples: each agent's action bound (distance.py explains)."""
    return np.array([config.max_force] * keep.ACTION_DIM + [keep.MAX_OPPONENT_FORCE] * keep.ACTION_DIM)


@dataclass
class Rollout:
    """Episodes played in a batch of Keep envs; ``collection`` holds what PPO trains on."""

    episodes: EpisodeBatch
    returns: np.ndarray
    z: np.ndarray | None
    collection: Collection | None


def rollout(env: keep.KeepBatch, learner: PPO | None, opponents: np.ndarray, labels: np.ndarray,
            rng: np.random.Generator, deterministic: bool = False) -> Rollout:
    """One episode in each env against opponents (N, 3); learner None plays a uniformly random ego."""
    n, horizon = env.num_envs, env.config.episode_length
    bound = env.config.max_force
    obs = env.reset()
    obs_hist = np.empty((n, horizon + 1, keep.OBS_DIM), np.float32)
    actions = np.empty((n, horizon, keep.ACTION_DIM), np.float32)
    opp_actions = np.empty((n, horizon, keep.ACTION_DIM), np.float32)
    rewards = np.empty((n, horizon), np.float32)
    raw = np.empty((n, horizon, keep.ACTION_DIM), np.float32)
    logprobs = np.empty((n, horizon), np.float32)
    values = np.empty((n, horizon + 1), np.float32)
    z_hist = None
    state = None
    obs_hist[:, 0] = obs
    for t in range(horizon + 1):
        z = None
        if learner is not None:
            z, state = learner.encode_step(obs, state)
            if z is not None:
                if z_hist is None:
                    z_hist = np.empty((n, horizon + 1, z.shape[1]), np.float32)
                z_hist[:, t] = z.numpy()
        if t == horizon:
            if learner is not None:
                values[:, t] = learner.bootstrap_value(obs, z)
            break
        if learner is None:
            actions[:, t] = rng.uniform(-bound, bound, (n, keep.ACTION_DIM))
        else:
            actions[:, t], raw[:, t], logprobs[:, t], values[:, t] = learner.act(obs, z, deterministic)
        opp_actions[:, t] = keep.puller_force(obs, opponents)
        obs, rewards[:, t], _ = env.step(actions[:, t], opp_actions[:, t])
        obs_hist[:, t + 1] = obs
    batch = EpisodeBatch(obs_hist, actions, opp_actions, rewards, labels)
    collection = None if learner is None else Collection(obs_hist, z_hist, raw, logprobs, values, rewards)
    return Rollout(batch, rewards.sum(axis=1), z_hist, collection)


def estimate_samples(env: keep.KeepBatch, learner: PPO | None, train: np.ndarray, num_sample: int,
                     rng: np.random.Generator) -> np.ndarray:
    """(a, a_o) samples (K, num_sample * T, 4) from num_sample episodes per training opponent.

    ``env`` holds K * num_sample envs; env k * num_sample + i plays opponent k. The ego is uniformly random
    (learner None) or the current stochastic policy (MPR-RS: "fixing its own policy and exploration").
    """
    labels = np.repeat(np.arange(len(train)), num_sample)
    out = rollout(env, learner, train[labels], labels, rng).episodes
    pairs = np.concatenate([out.actions, out.opponent_actions], axis=2)  # (K * num_sample, T, 4)
    return pairs.reshape(len(train), -1, SAMPLE_DIM)


def policy_distance(samples: np.ndarray, projections: np.ndarray, scale: np.ndarray, normalize: bool
                    ) -> np.ndarray:
    """d2 by sliced Wasserstein; scaled so that its largest entry is 1 when normalize is set (ablation)."""
    d2 = sw_d2_matrix(samples, projections, scale)
    return d2 / d2.max() if normalize and d2.max() > 0 else d2


def draw_test_opponents(cfg, n: int, rng: np.random.Generator) -> np.ndarray:
    if cfg.test_opponent is None:
        return keep.sample_test_opponents(n, rng)
    return np.tile(np.asarray(cfg.test_opponent, dtype=np.float64), (n, 1))


def train_run(cfg, method_name: str, seed: int, out: Path, progress=None) -> dict:
    """Algorithm 1 (PPO) for one method and seed on Keep; writes the run's folder and returns its result."""
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    method = get_method(method_name)
    pcfg = cfg.ppo
    seeds = np.random.SeedSequence(seed).spawn(6)
    rng = np.random.default_rng(seeds[0])
    n_collect = cfg.num_envs
    train_env = keep.KeepBatch(n_collect, seed=int(seeds[1].generate_state(1)[0]))
    test_env = keep.KeepBatch(cfg.test_episodes, seed=int(seeds[2].generate_state(1)[0]))
    train = keep.check_opponents(cfg.train_opponents)
    k = len(train)
    sample_env = keep.KeepBatch(k * cfg.num_sample, seed=int(seeds[3].generate_state(1)[0]))
    sample_rng = np.random.default_rng(seeds[4])
    test_rng = np.random.default_rng(seeds[5])
    projections = random_projections(SAMPLE_DIM, cfg.num_projections, np.random.default_rng(seed))
    scale = sample_scale(train_env.config)
    horizon = train_env.config.episode_length
    learner = PPO(keep.OBS_DIM, keep.ACTION_DIM, keep.ACTION_DIM, train_env.config.max_force, method, pcfg)
    buffer = EpisodeBuffer(pcfg.buffer_episodes, horizon, keep.OBS_DIM, np.float32, np.float32,
                           (keep.ACTION_DIM,), (keep.ACTION_DIM,))
    folder = study.run_dir(out, method_name, seed)
    folder.mkdir(parents=True, exist_ok=True)

    # Lines 2-8: the initial samples with a uniformly random ego (every method logs d2; MPR uses it).
    samples = estimate_samples(sample_env, None, train, cfg.num_sample, sample_rng)
    d2 = policy_distance(samples, projections, scale, cfg.normalize_d2)
    d2_history = [(0, d2)]

    steps_per_iteration = n_collect * horizon
    test_returns, rows, logs = [], [], {}
    step = 0
    next_test, next_resample = cfg.test_every, cfg.resample_every
    start = time.time()
    while step < cfg.total_steps:
        labels = rng.integers(0, k, n_collect)
        played = rollout(train_env, learner, train[labels], labels, rng)
        buffer.add(played.episodes)
        step += steps_per_iteration
        logs = {"train_return": float(played.returns.mean()), **learner.update(played.collection, rng),
                **learner.update_encoder(buffer, d2, rng)}
        if method.resample and step >= next_resample:
            samples = estimate_samples(sample_env, learner, train, cfg.num_sample, sample_rng)
            d2 = policy_distance(samples, projections, scale, cfg.normalize_d2)
            d2_history.append((step, d2))
            next_resample += cfg.resample_every
        while step >= next_test:
            opponents = draw_test_opponents(cfg, cfg.test_episodes, test_rng)
            test = rollout(test_env, learner, opponents, np.full(cfg.test_episodes, -1), rng, True)
            test_returns.append(float(test.returns.mean()))
            rows.append({"step": next_test, "test_return": test_returns[-1],
                         "test_return_ma": float(np.mean(test_returns[-cfg.moving_average:])),
                         "wall_s": round(time.time() - start, 2), **logs})
            next_test += cfg.test_every
        if progress is not None:
            progress.put(steps_per_iteration)

    analysis = {"d2_steps": np.array([s for s, _ in d2_history]), "d2": np.stack([m for _, m in d2_history])}
    reference = None
    if learner.phi is not None:
        z_mds, mds_opponents = mds_representations(cfg, learner, seed)
        analysis.update(z_mds=z_mds, mds_opponents=mds_opponents)
        reference = z_mds[:k].mean(axis=1).tolist()
    save_checkpoint(folder / "checkpoint.safetensors", learner.state_dict(), {
        "env": cfg.env, "method": method_name, "seed": seed, "ppo": pcfg.to_dict(),
        "obs_labels": list(keep.EGO_OBS_LABELS), "action_labels": list(keep.ACTION_LABELS),
        "action_bound": train_env.config.max_force,
        "opponents": [keep.Puller.of(t).label for t in train], "d2": d2.tolist(),
        "reference_representations": reference,
        "spec": spec_dict(env_spec(cfg.env), [keep.Puller.of(t).label for t in train])})
    atomic_write(folder / "analysis.npz", lambda tmp: study.save_npz(tmp, analysis))
    study.write_csv(folder / "metrics.csv", rows)
    result = {"method": method_name, "seed": seed, "final_test_return": rows[-1]["test_return_ma"],
              "wall_s": round(time.time() - start, 1), "steps": step}
    atomic_write(folder / "result.json", lambda tmp: Path(tmp).write_text(json.dumps(result, indent=2)))
    return result


def mds_representations(cfg, learner: PPO, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Average representation of each of ``mds_episodes`` episodes (greedy ego) against every training and
    unseen opponent (Appendix, Keep: "each point represents the average representation over one episode").
    Returns (z (M, mds_episodes, D), opponents (M, 3)), training opponents first."""
    opponents = keep.check_opponents((*cfg.train_opponents, *cfg.unseen_opponents))
    e = cfg.mds_episodes
    env = keep.KeepBatch(len(opponents) * e, seed=seed)
    labels = np.repeat(np.arange(len(opponents)), e)
    played = rollout(env, learner, opponents[labels], labels, np.random.default_rng(seed), True)
    z = played.z.mean(axis=1)
    return z.reshape(len(opponents), e, -1), opponents
