"""One env episode at a time with a scripted opponent: what the simulator bridge runs, ROS-free.

``Simulation`` owns a ``PushBatch(1)`` and samples the opponent of each episode uniformly from the
configured set with its own seeded generator. ``evaluate_in_process`` plays greedy episodes through the
same class, so a ROS graph on the same seed and checkpoint must give exactly the same returns
(test/test_graph.py holds it to that).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from mpr_ros.encoder import PhiStepper
from mpr_ros.learners.dqn import Actor
from mpr_ros.envs import push


@dataclass(frozen=True)
class EnvSpec:
    """What the graph needs to know about an env: labels of its per-step messages and its opponents."""

    name: str
    obs_labels: tuple[str, ...]
    action_labels: tuple[str, ...]
    """Labels of the action message's values (one discrete action: ("action",))."""
    joint_action_labels: tuple[str, ...]
    num_actions: int
    train_opponents: tuple[float, ...]
    test_opponents: tuple[float, ...]


ENVS = {
    "push": EnvSpec("push", push.EGO_OBS_LABELS, ("action",), ("ego_action", "opponent_action"),
                    push.NUM_ACTIONS, push.TRAIN_THRESHOLDS, (push.TEST_THRESHOLD,)),
}


def env_spec(env: str) -> EnvSpec:
    try:
        return ENVS[env]
    except KeyError:
        raise ValueError(f"unknown env {env!r}; expected one of {', '.join(ENVS)}") from None


def parse_opponents(env: str, opponents: str | Sequence[float]) -> tuple[float, ...]:
    """'train', 'test', '0.5' or '0.1,0.3' (or a sequence of d) -> thresholds d."""
    spec = env_spec(env)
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
    """Push, one episode at a time, against an opponent drawn per episode from ``opponents``."""

    def __init__(self, env: str = "push", opponents: str | Sequence[float] = "test", seed: int = 0,
                 config: push.PushConfig = push.PushConfig()):
        self.spec = env_spec(env)
        self.env = env
        self.opponents = tuple(push.Defender(d) for d in parse_opponents(env, opponents))
        seeds = np.random.SeedSequence(int(seed)).spawn(2)
        self._batch = push.PushBatch(1, config, seed=int(seeds[0].generate_state(1)[0]))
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
        self.opponent = self.opponents[int(self._opponent_rng.integers(len(self.opponents)))]
        ego, opp = self._batch.reset()
        self._opp_obs = opp
        self.t = 0
        self._done = False
        return self.episode, self.opponent.label, ego[0].copy()

    def step(self, ego_action: int) -> tuple[np.ndarray, tuple[int, int], float, bool]:
        """(next ego obs, (ego action, opponent action), reward, done) for one ego action."""
        if self._done:
            raise RuntimeError("no episode in progress; call start_episode()")
        a = int(ego_action)
        if not 0 <= a < self.spec.num_actions:
            raise ValueError(f"ego action must be in 0..{self.spec.num_actions - 1}, got {ego_action!r}")
        b = int(self.opponent.act(self._opp_obs)[0])
        ego, opp, reward, done = self._batch.step(np.array([a]), np.array([b]))
        self._opp_obs = opp
        self.t += 1
        self._done = bool(done)
        return ego[0].copy(), (a, b), float(reward[0]), self._done


def evaluate_in_process(learner, sim: Simulation, episodes: int, epsilon: float = 0.0,
                        rng: np.random.Generator | None = None) -> list[float]:
    """Returns of ``episodes`` episodes of ``learner`` (a DQN) in ``sim``, one phi step per observation.

    Exactly what the graph computes: the encoder steps phi once per observation (float32), the agent acts on
    the observation and that representation; returns are float sums in step order.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    stepper = PhiStepper(learner.phi) if learner.phi is not None else None
    actor = Actor(learner)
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
