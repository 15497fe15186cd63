"""The 1v1 Football study: Algorithm 1 with PPO (discrete) against the shooter pool, symmetric-KL d2.

Run through mpr_ros.study (``python -m mpr_ros.study --env football ...``), which owns the command line,
the results folder, resuming and the plots; this module is one Football run.

The ego is the goalkeeper. Each iteration plays ``num_envs`` episodes (16, Appendix D's collection; one
training shooter drawn per episode) on one gfootball engine, one after another: the engine is single
threaded, so a second engine in the same process would not play faster. The episodes go into phi's
buffer B; then PPO's updates on them and phi's updates on batches from B. MPR's d2 is the symmetric KL
between the 12 x 11 joint-action tables of ``num_sample`` episodes per training shooter with a uniformly
random goalkeeper (NoRS); MPR-RS re-estimates it with the current stochastic goalkeeper every
``resample_every`` env steps. The training set {pi_0, pi_0, pi_1, pi_2} holds pi_0 twice (paper): the two
labels get their own tables, so their d2 is small but not zero, which Triplet's loss pushes apart anyway.

Tests: every ``test_every`` env steps, ``test_episodes`` episodes with the most probable action, cycling
through the test shooters pi_3 .. pi_9 (or the one ``test_opponent``). The shooters sample their
actions; their generators are seeded per run, so a run is reproducible given its seed.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mpr_ros import football_pool, study
from mpr_ros.buffer import EpisodeBatch, EpisodeBuffer
from mpr_ros.checkpoint import atomic_write, save_checkpoint
from mpr_ros.distance import joint_action_table
from mpr_ros.envs import env_spec, football, spec_dict
from mpr_ros.learners.ppo import PPO, Collection
from mpr_ros.methods import get_method

NUM_ACTIONS = len(football.GOALKEEPER_ACTIONS)
NUM_OPPONENT_ACTIONS = len(football.SHOOTER_ACTIONS)


@dataclass
class Rollout:
    """Episodes played against shooters; ``collection`` holds what PPO trains on."""

    episodes: EpisodeBatch
    returns: np.ndarray
    z: np.ndarray | None
    collection: Collection | None
    goals: np.ndarray
    """Goals conceded per episode."""


def rollout(match: football.FootballMatch, learner: PPO | None, shooters: list, labels: np.ndarray,
            rng: np.random.Generator, deterministic: bool = False) -> Rollout:
    """Episode i against shooters[i]; learner None plays a uniformly random goalkeeper."""
    n, horizon = len(shooters), match.config.episode_steps
    obs_hist = np.empty((n, horizon + 1, football.OBS_DIM), np.float32)
    actions = np.empty((n, horizon), np.int64)
    opp_actions = np.empty((n, horizon), np.int64)
    rewards = np.empty((n, horizon), np.float32)
    logprobs = np.empty((n, horizon), np.float32)
    values = np.empty((n, horizon + 1), np.float32)
    z_hist = None
    goals = np.zeros(n, np.int64)
    for i, shooter in enumerate(shooters):
        shooter.reset()
        shooter_obs, obs = match.reset(seed=int(rng.integers(2**31)))
        state = None
        for t in range(horizon + 1):
            obs_hist[i, t] = obs
            z = None
            if learner is not None:
                z, state = learner.encode_step(obs[None], state)
                if z is not None:
                    if z_hist is None:
                        z_hist = np.empty((n, horizon + 1, z.shape[1]), np.float32)
                    z_hist[i, t] = z[0].numpy()
            if t == horizon:
                if learner is not None:
                    values[i, t] = learner.bootstrap_value(obs[None], z)[0]
                break
            if learner is None:
                actions[i, t] = rng.integers(NUM_ACTIONS)
            else:
                a, _, lp, v = learner.act(obs[None], z, deterministic)
                actions[i, t], logprobs[i, t], values[i, t] = a[0], lp[0], v[0]
            opp_actions[i, t] = shooter.act(shooter_obs)
            shooter_obs, obs, rewards[i, t], outcome, _ = match.step(opp_actions[i, t], actions[i, t])
            goals[i] += outcome == "goal"
    batch = EpisodeBatch(obs_hist, actions, opp_actions, rewards, labels)
    collection = None if learner is None else Collection(obs_hist, z_hist, actions, logprobs, values, rewards)
    return Rollout(batch, rewards.sum(axis=1), z_hist, collection, goals)


def estimate_tables(match, learner: PPO | None, shooters: list, num_sample: int,
                    rng: np.random.Generator) -> np.ndarray:
    """Joint-action tables (K, 12, 11) from num_sample episodes against each training shooter."""
    labels = np.repeat(np.arange(len(shooters)), num_sample)
    out = rollout(match, learner, [shooters[k] for k in labels], labels, rng).episodes
    return np.stack([joint_action_table(out.actions[labels == k], out.opponent_actions[labels == k],
                                        NUM_ACTIONS, NUM_OPPONENT_ACTIONS) for k in range(len(shooters))])


def shooter_ids(cfg) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(training shooter ids, test shooter ids) of a study config."""
    test = tuple(cfg.unseen_opponents) if cfg.test_opponent is None else (int(cfg.test_opponent),)
    return tuple(int(i) for i in cfg.train_opponents), test


def train_run(cfg, method_name: str, seed: int, out: Path, progress=None) -> dict:
    """Algorithm 1 (PPO) for one method and seed on 1v1 Football; writes the run's folder."""
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    method = get_method(method_name)
    pcfg = cfg.ppo
    seeds = np.random.SeedSequence(seed).spawn(5)
    rng, sample_rng, test_rng = (np.random.default_rng(s) for s in seeds[:3])
    match = football.FootballMatch(seed=int(seeds[3].generate_state(1)[0]))
    pool = Path(cfg.pool) if cfg.pool else football_pool.SHIPPED_POOL
    train_ids, test_ids = shooter_ids(cfg)
    shooter_seeds = iter(seeds[4].spawn(len(train_ids) + len(test_ids)))
    # one Shooter per training label: pi_0 twice is two players of one policy, each with its own dice
    train = [football_pool.load_shooter(i, pool, next(shooter_seeds)) for i in train_ids]
    test = [football_pool.load_shooter(i, pool, next(shooter_seeds)) for i in test_ids]
    k = len(train)
    horizon = match.config.episode_steps
    learner = PPO(football.OBS_DIM, NUM_ACTIONS, NUM_OPPONENT_ACTIONS, None, method, pcfg)
    buffer = EpisodeBuffer(pcfg.buffer_episodes, horizon, football.OBS_DIM)
    folder = study.run_dir(out, method_name, seed)
    folder.mkdir(parents=True, exist_ok=True)

    # Lines 2-8: the initial tables with a uniformly random goalkeeper (every method logs d2; MPR uses it).
    tables = estimate_tables(match, None, train, cfg.num_sample, sample_rng)
    d2 = study.policy_distance(tables, cfg.normalize_d2)
    d2_history = [(0, d2)]
    initial_tables = tables

    n_collect = cfg.num_envs
    steps_per_iteration = n_collect * horizon
    test_returns, rows, logs = [], [], {}
    step = 0
    next_test, next_resample = cfg.test_every, cfg.resample_every
    start = time.time()
    while step < cfg.total_steps:
        labels = rng.integers(0, k, n_collect)
        played = rollout(match, learner, [train[j] for j in labels], labels, rng)
        buffer.add(played.episodes)
        step += steps_per_iteration
        logs = {"train_return": float(played.returns.mean()), **learner.update(played.collection, rng),
                **learner.update_encoder(buffer, d2, rng)}
        if method.resample and step >= next_resample:
            tables = estimate_tables(match, learner, train, cfg.num_sample, sample_rng)
            d2 = study.policy_distance(tables, cfg.normalize_d2)
            d2_history.append((step, d2))
            next_resample += cfg.resample_every
        while step >= next_test:
            opponents = [test[j % len(test)] for j in range(cfg.test_episodes)]
            played_test = rollout(match, learner, opponents, np.full(cfg.test_episodes, -1), test_rng, True)
            test_returns.append(float(played_test.returns.mean()))
            rows.append({"step": next_test, "test_return": test_returns[-1],
                         "test_return_ma": float(np.mean(test_returns[-cfg.moving_average:])),
                         "test_goals_per_episode": float(played_test.goals.mean()),
                         "wall_s": round(time.time() - start, 2), **logs})
            next_test += cfg.test_every
        if progress is not None:
            progress.put(steps_per_iteration)

    analysis = {"d2_steps": np.array([s for s, _ in d2_history]), "d2": np.stack([m for _, m in d2_history]),
                "initial_tables": initial_tables}
    reference = None
    if learner.phi is not None:
        z_mds, mds_opponents = mds_representations(cfg, learner, match, train_ids, test_ids, pool, seed)
        analysis.update(z_mds=z_mds, mds_opponents=mds_opponents)
        # the reference of each training label: its shooter's centroid (pi_0's for both pi_0 labels)
        distinct = list(dict.fromkeys(train_ids))
        reference = [z_mds[distinct.index(i)].mean(axis=0).tolist() for i in train_ids]
    match.close()
    save_checkpoint(folder / "checkpoint.safetensors", learner.state_dict(), {
        "env": cfg.env, "method": method_name, "seed": seed, "ppo": pcfg.to_dict(),
        "obs_labels": list(football.OBS_LABELS), "action_labels": list(football.GOALKEEPER_ACTION_LABELS),
        "action_bound": None, "opponents": [f"pi_{i}" for i in train_ids], "d2": d2.tolist(),
        "reference_representations": reference, "pool": str(pool),
        "spec": spec_dict(env_spec(cfg.env), [f"pi_{i}" for i in train_ids])})
    atomic_write(folder / "analysis.npz", lambda tmp: study.save_npz(tmp, analysis))
    study.write_csv(folder / "metrics.csv", rows)
    result = {"method": method_name, "seed": seed, "final_test_return": rows[-1]["test_return_ma"],
              "wall_s": round(time.time() - start, 1), "steps": step}
    atomic_write(folder / "result.json", lambda tmp: Path(tmp).write_text(json.dumps(result, indent=2)))
    return result


def mds_representations(cfg, learner: PPO, match, train_ids, test_ids, pool: Path, seed: int
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Average representation of each of ``mds_episodes`` episodes (greedy goalkeeper) against every
    distinct training shooter and every test shooter. Returns (z (M, mds_episodes, D), shooter ids (M,)),
    training shooters first."""
    ids = list(dict.fromkeys((*train_ids, *test_ids)))
    e = cfg.mds_episodes
    rng = np.random.default_rng(seed)
    shooters = [football_pool.load_shooter(i, pool, rng.integers(2**31)) for i in ids]
    labels = np.repeat(np.arange(len(ids)), e)
    played = rollout(match, learner, [shooters[j] for j in labels], labels, rng, True)
    z = played.z.mean(axis=1)
    return z.reshape(len(ids), e, -1), np.array(ids)
