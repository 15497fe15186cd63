"""The 1v1 Football study: Algorithm 1 with PPO (discrete) against the shooter pool, symmetric-KL d2 (the run
loop: mpr_ros.studies.run).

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

import functools
from pathlib import Path

import numpy as np

from mpr_ros.buffer import EpisodeBuffer
from mpr_ros.distance import kl_d2_matrix
from mpr_ros.envs import football, football_shooters
from mpr_ros.learners.ppo import PPO
from mpr_ros.studies import run
from mpr_ros.studies.run import Rollout, Trajectories

NUM_ACTIONS = len(football.GOALKEEPER_ACTIONS)
NUM_OPPONENT_ACTIONS = len(football.SHOOTER_ACTIONS)
TOLD_LABELS = tuple(f"previous_{name}" for name in football.SHOOTER_ACTION_LABELS)


def told_previous_action(opponent_actions: np.ndarray, t: int) -> np.ndarray:
    """ppo+oracle's told vector (N, 11) at observation t: the one-hot of each shooter's action at step t - 1
    of ``opponent_actions`` (N, >= t), all zeros at t = 0, before it has acted. A shooter's identity says
    nothing about an unseen one; its last action is what PPO+ActPred learns to predict."""
    told = np.zeros((len(opponent_actions), NUM_OPPONENT_ACTIONS), np.float32)
    if t > 0:
        told[np.arange(len(told)), opponent_actions[:, t - 1]] = 1.0
    return told


def rollout(match: football.FootballMatch, learner: PPO | None, shooters: list, labels: np.ndarray,
            rng: np.random.Generator, deterministic: bool = False) -> Rollout:
    """Episode i against shooters[i]; learner None plays a uniformly random goalkeeper."""
    n, horizon = len(shooters), match.config.episode_steps
    played = Trajectories(n, horizon, football.OBS_DIM)
    goals = np.zeros(n, np.int64)
    for i, shooter in enumerate(shooters):
        shooter.reset()
        shooter_obs, obs = match.reset(seed=int(rng.integers(2**31)))
        played.state = None
        for t in range(horizon + 1):
            z = played.observe(learner, obs[None], t, slice(i, i + 1),
                               told_previous_action(played.opponent_actions[i:i + 1], t))
            if t == horizon:
                if learner is not None:
                    played.values[i, t] = learner.bootstrap_value(obs[None], z)[0]
                break
            if learner is None:
                played.actions[i, t] = rng.integers(NUM_ACTIONS)
            else:
                a, _, lp, v = learner.act(obs[None], z, deterministic)
                played.actions[i, t], played.logprobs[i, t], played.values[i, t] = a[0], lp[0], v[0]
            played.opponent_actions[i, t] = shooter.act(shooter_obs)
            shooter_obs, obs, played.rewards[i, t], outcome, _ = match.step(played.opponent_actions[i, t],
                                                                            played.actions[i, t])
            goals[i] += outcome == "goal"
    return Rollout(played.episodes(labels), played.z, None if learner is None else played.collection(), goals)


def estimate_tables(match, learner: PPO | None, shooters: list, num_sample: int,
                    rng: np.random.Generator) -> np.ndarray:
    """Joint-action tables (K, 12, 11) from num_sample episodes against each training shooter."""
    labels = run.sample_labels(len(shooters), num_sample)
    out = rollout(match, learner, [shooters[k] for k in labels], labels, rng).episodes
    return run.joint_action_tables(out, len(shooters), NUM_ACTIONS, NUM_OPPONENT_ACTIONS)


def shooter_ids(cfg) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(training shooter ids, test shooter ids) of a study config."""
    test = tuple(cfg.unseen_opponents) if cfg.test_opponent is None else (int(cfg.test_opponent),)
    return tuple(int(i) for i in cfg.train_opponents), test


class FootballRun(run.EnvRun):
    """Football's parts of one run: one engine, random streams for training, sampling, tests, the engine and
    the shooters."""

    def __init__(self, cfg, method, seed: int):
        self.cfg, self.seed = cfg, seed
        seeds = np.random.SeedSequence(seed).spawn(5)
        self.rng, self.sample_rng, self.test_rng = (np.random.default_rng(s) for s in seeds[:3])
        self.match = football.FootballMatch(seed=int(seeds[3].generate_state(1)[0]))
        self.pool = Path(cfg.pool) if cfg.pool else football_shooters.SHIPPED_POOL
        self.train_ids, self.test_ids = shooter_ids(cfg)
        shooter_seeds = iter(seeds[4].spawn(len(self.train_ids) + len(self.test_ids)))
        # one Shooter per training label: pi_0 twice is two players of one policy, each with its own dice
        self.train = [football_shooters.load_shooter(i, self.pool, next(shooter_seeds))
                      for i in self.train_ids]
        self.test_shooters = [football_shooters.load_shooter(i, self.pool, next(shooter_seeds))
                              for i in self.test_ids]
        self.k = len(self.train)
        horizon = self.match.config.episode_steps
        self.told_labels = TOLD_LABELS if method.oracle else ()
        self.learner = PPO(football.OBS_DIM, NUM_ACTIONS, NUM_OPPONENT_ACTIONS, None, method, cfg.ppo,
                           len(self.told_labels))
        self.buffer = EpisodeBuffer(cfg.ppo.buffer_episodes, horizon, football.OBS_DIM)
        self.steps_per_iteration = cfg.num_envs * horizon
        self.opponent_labels = [f"pi_{i}" for i in self.train_ids]

    def estimate_d2(self, learner) -> np.ndarray:
        tables = estimate_tables(self.match, learner, self.train, self.cfg.num_sample, self.sample_rng)
        if learner is None:
            self.initial_tables = tables
        return kl_d2_matrix(tables)

    def iterate(self, step: int, d2: np.ndarray) -> dict:
        labels = self.rng.integers(0, self.k, self.cfg.num_envs)
        played = rollout(self.match, self.learner, [self.train[j] for j in labels], labels, self.rng)
        self.buffer.add(played.episodes)
        return {"train_return": float(played.returns.mean()),
                **self.learner.update(played.collection, self.rng),
                **self.learner.update_encoder(self.buffer, d2, self.rng)}

    def test(self) -> tuple[float, dict]:
        n = self.cfg.test_episodes
        opponents = [self.test_shooters[j % len(self.test_shooters)] for j in range(n)]
        played = rollout(self.match, self.learner, opponents, np.full(n, -1), self.test_rng, True)
        return float(played.returns.mean()), {"test_goals_per_episode": float(played.goals.mean())}

    def representations(self) -> tuple[dict, list]:
        """The average representation of each of ``mds_episodes`` episodes (greedy goalkeeper) against every
        distinct training shooter and every test shooter: z_mds (M, mds_episodes, D) and mds_opponents (the
        shooter ids, M), training shooters first. The reference of each training label is its shooter's
        centroid (pi_0's for both pi_0 labels)."""
        ids = list(dict.fromkeys((*self.train_ids, *self.test_ids)))
        e = self.cfg.mds_episodes
        rng = np.random.default_rng(self.seed)
        shooters = [football_shooters.load_shooter(i, self.pool, rng.integers(2**31)) for i in ids]
        labels = run.sample_labels(len(ids), e)
        played = rollout(self.match, self.learner, [shooters[j] for j in labels], labels, rng, True)
        z_mds = played.z.mean(axis=1).reshape(len(ids), e, -1)
        distinct = list(dict.fromkeys(self.train_ids))
        reference = [z_mds[distinct.index(i)].mean(axis=0).tolist() for i in self.train_ids]
        return dict(z_mds=z_mds, mds_opponents=np.array(ids)), reference

    def metadata(self) -> dict:
        return {"ppo": self.cfg.ppo.to_dict(), "obs_labels": list(football.OBS_LABELS),
                "action_labels": list(football.GOALKEEPER_ACTION_LABELS), "action_bound": None,
                "pool": str(self.pool)}

    def close(self) -> None:
        self.match.close()


train_run = functools.partial(run.train_run, FootballRun)
"""Football's one run, train_run(cfg, method_name, seed, out, progress=None) -> result (its description's)."""
