"""One env episode at a time with a scripted opponent: what the simulator bridge runs, ROS-free.

``Simulation`` owns a ``PushBatch(1)`` or a ``KeepBatch(1)`` and samples the opponent of each episode
uniformly from the configured set with its own seeded generator (Keep's ``test``: a new random opponent
per episode from the paper's ranges). ``evaluate_in_process`` plays greedy episodes through the
same class, so a ROS graph on the same seed and checkpoint must give exactly the same returns
(test/test_graph.py holds it to that).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from mpr_ros.encoder import make_stepper
from mpr_ros.envs import keep, push
from mpr_ros.learners import dqn, ppo


@dataclass(frozen=True)
class EnvSpec:
    """What the graph needs to know about an env: labels of its per-step messages and its opponents."""

    name: str
    obs_labels: tuple[str, ...]
    action_labels: tuple[str, ...]
    """Labels of the action message's values (one discrete action: ("action",))."""
    joint_action_labels: tuple[str, ...]
    num_actions: int
    """Discrete actions per agent; 0 for continuous actions."""
    train_opponents: tuple
    """Push: thresholds d; Keep: (angle, distance, force) triples."""
    test_opponents: tuple
    """Push: (0.5,); Keep: () for a new random opponent per episode from the paper's test ranges."""
    action_bound: float | None = None
    """Continuous actions: the bound of each of the ego's action values; None for discrete actions."""


ENVS = {
    "push": EnvSpec("push", push.EGO_OBS_LABELS, ("action",), ("ego_action", "opponent_action"),
                    push.NUM_ACTIONS, push.TRAIN_THRESHOLDS, (push.TEST_THRESHOLD,)),
    "keep": EnvSpec("keep", keep.EGO_OBS_LABELS, keep.ACTION_LABELS,
                    ("ego_force_x", "ego_force_y", "opponent_force_x", "opponent_force_y"),
                    0, keep.TRAIN_OPPONENTS, (), keep.KeepConfig().max_force),
}


def env_spec(env: str) -> EnvSpec:
    try:
        return ENVS[env]
    except KeyError:
        raise ValueError(f"unknown env {env!r}; expected one of {', '.join(ENVS)}") from None


def parse_opponents(env: str, opponents: str | Sequence) -> tuple:
    """Push: 'train', 'test', '0.5' or '0.1,0.3' (or a sequence of d) -> thresholds d.
    Keep: 'train', 'test' (-> (), random per episode), 'unseen', '(45,1,0.5),(0,1,0.3)' or a sequence of
    triples -> (angle, distance, force) triples."""
    spec = env_spec(env)
    if env == "keep":
        if isinstance(opponents, str):
            text = opponents.strip()
            named = {"train": spec.train_opponents, "test": spec.test_opponents,
                     "unseen": keep.UNSEEN_OPPONENTS}
            return named[text] if text in named else keep.parse_opponent_spec(text)
        triples = tuple(keep.Puller.of(t).triple for t in opponents)
        if not triples:
            raise ValueError("opponents must name at least one opponent")
        return triples
    if isinstance(opponents, str):
        text = opponents.strip()
        if text == "train":
            return spec.train_opponents
        if text == "test":
            return spec.test_opponents
        try:
            values = tuple(float(x) for x in text.split(","))
        except ValueError:
            raise ValueError(f"opponents must be 'train', 'test' or a comma list of d, got "
                             f"{opponents!r}") from None
    else:
        values = tuple(float(x) for x in opponents)
    if not values:
        raise ValueError("opponents must name at least one opponent")
    for d in values:
        push.Defender(d)  # validates: finite, >= 0
    return values


class Simulation:
    """Push or Keep, one episode at a time, against an opponent drawn per episode from ``opponents``.

    ``config`` is the env's config (PushConfig or KeepConfig); None takes the env's default.
    """

    def __init__(self, env: str = "push", opponents: str | Sequence = "test", seed: int = 0,
                 config: push.PushConfig | keep.KeepConfig | None = None):
        self.spec = env_spec(env)
        self.env = env
        seeds = np.random.SeedSequence(int(seed)).spawn(2)
        batch_seed = int(seeds[0].generate_state(1)[0])
        if env == "keep":
            self.opponents = tuple(keep.Puller(*t) for t in parse_opponents(env, opponents))
            self._batch = keep.KeepBatch(1, config or keep.KeepConfig(), seed=batch_seed)
        else:
            self.opponents = tuple(push.Defender(d) for d in parse_opponents(env, opponents))
            self._batch = push.PushBatch(1, config or push.PushConfig(), seed=batch_seed)
        self._opponent_rng = np.random.default_rng(seeds[1])
        self.episode = -1
        self.t = 0
        self.opponent: push.Defender | None = None
        self._opp_obs: np.ndarray | None = None
        self._done = True

    @property
    def obs_labels(self) -> tuple[str, ...]:
        return self.spec.obs_labels

    @property
    def action_labels(self) -> tuple[str, ...]:
        return self.spec.action_labels

    @property
    def joint_action_labels(self) -> tuple[str, ...]:
        return self.spec.joint_action_labels

    @property
    def episode_length(self) -> int:
        return self._batch.config.episode_length

    @property
    def dt(self) -> float:
        return self._batch.config.dt

    def start_episode(self) -> tuple[int, str, np.ndarray]:
        """Begin the next episode: (episode id counting from 0, opponent label, first ego obs (obs_dim,))."""
        self.episode += 1
        if self.opponents:
            self.opponent = self.opponents[int(self._opponent_rng.integers(len(self.opponents)))]
        else:  # Keep's test: a new random opponent
            self.opponent = keep.Puller(*keep.sample_test_opponents(1, self._opponent_rng)[0])
        if self.env == "keep":
            ego = opp = self._batch.reset()
        else:
            ego, opp = self._batch.reset()
        self._opp_obs = opp
        self.t = 0
        self._done = False
        return self.episode, self.opponent.label, ego[0].copy()

    def step(self, ego_action) -> tuple[np.ndarray, tuple, float, bool]:
        """(next ego obs, joint action, reward, done) for one ego action.

        Push: an int action; the joint action is (ego action, opponent action). Keep: a force of shape (2,)
        within the action bound; the joint action is (ego force x, y, opponent force x, y).
        """
        if self._done:
            raise RuntimeError("no episode in progress; call start_episode()")
        if self.env == "keep":
            return self._step_keep(ego_action)
        a = int(ego_action)
        if not 0 <= a < self.spec.num_actions:
            raise ValueError(f"ego action must be in 0..{self.spec.num_actions - 1}, got {ego_action!r}")
        b = int(self.opponent.act(self._opp_obs)[0])
        ego, opp, reward, done = self._batch.step(np.array([a]), np.array([b]))
        self._opp_obs = opp
        self.t += 1
        self._done = bool(done)
        return ego[0].copy(), (a, b), float(reward[0]), self._done

    def _step_keep(self, ego_action) -> tuple[np.ndarray, tuple, float, bool]:
        a = np.asarray(ego_action, dtype=np.float64)
        bound = self.spec.action_bound
        if a.shape != (keep.ACTION_DIM,):
            raise ValueError(f"ego action must be a force of shape ({keep.ACTION_DIM},), got shape {a.shape}")
        if not np.all(np.isfinite(a)) or np.abs(a).max() > bound:
            raise ValueError(f"ego action must be finite and within [-{bound:g}, {bound:g}] per axis, "
                             f"got {a.tolist()}")
        b = self.opponent.act(self._opp_obs)
        obs, reward, done = self._batch.step(a[None], b)
        self._opp_obs = obs
        self.t += 1
        self._done = bool(done)
        return obs[0].copy(), (*a.tolist(), *b[0].tolist()), float(reward[0]), self._done


def make_actor(learner: dqn.DQN | ppo.PPO) -> dqn.Actor | ppo.Actor:
    """The learner's chooser of one action for one observation and its representation."""
    return ppo.Actor(learner) if isinstance(learner, ppo.PPO) else dqn.Actor(learner)


def evaluate_in_process(learner, sim: Simulation, episodes: int, epsilon: float = 0.0,
                        rng: np.random.Generator | None = None) -> list[float]:
    """Returns of ``episodes`` episodes of ``learner`` (a DQN on Push, a PPO on Keep) in ``sim``, one phi
    step per observation.

    Exactly what the graph computes: the encoder steps phi once per observation (float32), the agent acts on
    the observation and that representation (PPO: the policy's mean, clipped to the action bound; epsilon
    applies to DQN only); returns are float sums in step order.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    stepper = make_stepper(learner.phi) if learner.phi is not None else None
    actor = make_actor(learner)
    returns = []
    for _ in range(episodes):
        _, _, obs = sim.start_episode()
        state, total = None, 0.0
        for t in range(sim.episode_length + 1):
            obs32 = np.asarray(obs, dtype=np.float32)
            z = None
            if stepper is not None:
                z, state = stepper.step(obs32, state)
            if t == sim.episode_length:
                break
            action = actor.act(obs32, z, epsilon, rng)
            obs, _, reward, _ = sim.step(action)
            total += reward
        returns.append(total)
    return returns


__all__ = ["ENVS", "EnvSpec", "Simulation", "env_spec", "evaluate_in_process", "parse_opponents"]
