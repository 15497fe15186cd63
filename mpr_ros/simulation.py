"""One env episode at a time with a scripted opponent: what the simulator bridge runs, ROS-free.

``Simulation`` owns the core its env's description names: a ``PushBatch(1)``, a ``KeepBatch(1)`` or a
``FootballMatch`` (1v1 Football, with shooters of the pool as opponents) for the three, and samples the
opponent of each episode uniformly from the configured set with its own seeded generator (Keep's ``test``:
a new random opponent per episode from the paper's ranges). ``evaluate_in_process`` plays greedy episodes
through the same class, so a ROS graph on the same seed and checkpoint must give exactly the same returns
(test/test_graph.py, test_graph_keep.py and test_graph_football.py hold it to that).

Football needs the football extra (gfootball); this module imports without it, and only a football
``Simulation`` imports gfootball (``FootballNotInstalledError`` names the install command).
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from mpr_ros.checkpoint import CheckpointError
from mpr_ros.encoder import make_stepper
from mpr_ros.envs import env_spec, football, football_shooters, keep, push
from mpr_ros.learners import dqn, ppo


def parse_opponents(env: str, opponents: str | Sequence) -> tuple:
    """The opponents named by ``opponents`` for ``env``, through its description's parser
    (mpr_ros.envs.builtin documents Push's, Keep's and Football's specs)."""
    return env_spec(env).parse_opponents(opponents)


class _BatchSimulator:
    """The part Push's and Keep's cores share: one episode of a batched numpy env of size 1 (``_batch``)."""

    _batch: push.PushBatch | keep.KeepBatch

    @property
    def episode_length(self) -> int:
        return self._batch.config.episode_length

    @property
    def dt(self) -> float:
        return self._batch.config.dt

    def close(self) -> None:
        pass


class PushSimulator(_BatchSimulator):
    """Push's core of a Simulation: a PushBatch(1) against defenders of thresholds d."""

    def __init__(self, spec, opponents, seed: int, config: push.PushConfig | None, pool):
        self.spec = spec
        self.opponents = tuple(push.Defender(d) for d in spec.parse_opponents(opponents))
        self._batch = push.PushBatch(1, config or push.PushConfig(), seed=seed)

    def reset(self, opponent) -> tuple[np.ndarray, np.ndarray]:
        ego, opp = self._batch.reset()
        return ego[0].copy(), opp

    def step(self, ego_action, opponent, opp_obs) -> tuple[np.ndarray, tuple, float, bool, np.ndarray]:
        a = int(ego_action)
        if not 0 <= a < self.spec.num_actions:
            raise ValueError(f"ego action must be in 0..{self.spec.num_actions - 1}, got {ego_action!r}")
        b = int(opponent.act(opp_obs)[0])
        ego, opp, reward, done = self._batch.step(np.array([a]), np.array([b]))
        return ego[0].copy(), (a, b), float(reward[0]), bool(done), opp


class KeepSimulator(_BatchSimulator):
    """Keep's core of a Simulation: a KeepBatch(1) against pullers; no opponents (Keep's test) is a new random
    puller per episode from the paper's test ranges."""

    def __init__(self, spec, opponents, seed: int, config: keep.KeepConfig | None, pool):
        self.spec = spec
        self.opponents = tuple(keep.Puller(*t) for t in spec.parse_opponents(opponents))
        self._batch = keep.KeepBatch(1, config or keep.KeepConfig(), seed=seed)

    def new_opponent(self, rng: np.random.Generator) -> keep.Puller:
        return keep.Puller(*keep.sample_test_opponents(1, rng)[0])

    def reset(self, opponent) -> tuple[np.ndarray, np.ndarray]:
        obs = self._batch.reset()
        return obs[0].copy(), obs

    def step(self, ego_action, opponent, opp_obs) -> tuple[np.ndarray, tuple, float, bool, np.ndarray]:
        a = np.asarray(ego_action, dtype=np.float64)
        bound = self.spec.action_bound
        if a.shape != (keep.ACTION_DIM,):
            raise ValueError(f"ego action must be a force of shape ({keep.ACTION_DIM},), got shape {a.shape}")
        if not np.all(np.isfinite(a)) or np.abs(a).max() > bound:
            raise ValueError(f"ego action must be finite and within [-{bound:g}, {bound:g}] per axis, "
                             f"got {a.tolist()}")
        b = opponent.act(opp_obs)
        obs, reward, done = self._batch.step(a[None], b)
        return obs[0].copy(), (*a.tolist(), *b[0].tolist()), float(reward[0]), bool(done), obs


class FootballSimulator:
    """Football's core of a Simulation: a FootballMatch, the ego the goalkeeper, the opponent a pool shooter.

    Each episode draws, from the core's own generator, the seed of the match's reset and the seed of the
    shooter's rng."""

    def __init__(self, spec, opponents, seed: int, config: football.FootballConfig | None, pool):
        football._require_gfootball()  # first: a missing extra is the error to report, not what follows
        self.spec = spec
        ids = spec.parse_opponents(opponents)
        pool = football_shooters.SHIPPED_POOL if pool is None else Path(pool)
        shooters = {}
        for i in dict.fromkeys(ids):
            try:
                shooters[i] = football_shooters.load_shooter(i, pool)
            except CheckpointError as e:
                raise CheckpointError(f"shooter pi_{i} of the pool {pool}: {e}; expected a shooter file "
                                      f"as 'python -m mpr_ros.studies.football_pool train --out {pool}' "
                                      f"writes it") from None
        self.pool = pool
        self.opponents = tuple(shooters[i] for i in ids)
        config = config or football.FootballConfig()
        if not isinstance(config, football.FootballConfig):
            raise ValueError(f"football config must be a FootballConfig, got {type(config).__name__}")
        self._match = football.FootballMatch(config, seed=seed)
        self._episode_rng = np.random.default_rng(seed)

    @property
    def episode_length(self) -> int:
        return self._match.config.episode_steps

    @property
    def dt(self) -> float:
        """gfootball's 100 physics steps per second of play."""
        return self._match.config.physics_steps_per_frame / 100.0

    def reset(self, opponent) -> tuple[np.ndarray, np.ndarray]:
        match_seed, shooter_seed = (int(x) for x in self._episode_rng.integers(2**31, size=2))
        opponent.rng = np.random.default_rng(shooter_seed)
        opponent.reset()
        opp, ego = self._match.reset(seed=match_seed)
        return ego.copy(), opp

    def step(self, ego_action, opponent, opp_obs) -> tuple[np.ndarray, tuple, float, bool, np.ndarray]:
        n = self.spec.num_actions
        if isinstance(ego_action, (bool, np.bool_)) or not isinstance(ego_action, (int, np.integer)) \
                or not 0 <= ego_action < n:
            raise ValueError(f"ego action must be an int goalkeeper action in 0..{n - 1} "
                             f"({', '.join(football.GOALKEEPER_ACTION_LABELS)}), got {ego_action!r}")
        a = int(ego_action)
        b = opponent.act(opp_obs)
        opp, ego, reward, _, truncated = self._match.step(b, a)
        return ego.copy(), (a, b), float(reward), bool(truncated), opp

    def close(self) -> None:
        self._match.close()


class Simulation:
    """An env, one episode at a time, against an opponent drawn per episode from ``opponents``: the env's
    description names its core (its ``simulator``: PushSimulator, KeepSimulator or FootballSimulator for the
    three), which this class drives.

    ``config`` is the env's config (PushConfig, KeepConfig or FootballConfig); None takes the env's default.
    A PettingZoo env's (mpr_ros.envs.parallel) is the policies of its other agents (``parse_others``).
    ``pool`` (Football only): the folder of the shooter pool; None is the shipped pool. Every shooter named
    in ``opponents`` is loaded here, so an id the pool lacks (ValueError) or a damaged file
    (CheckpointError) fails before any episode, and so does a missing football extra
    (FootballNotInstalledError, naming the install command).

    Football: the ego is the goalkeeper (actions 0..11), the opponent a pool shooter ``pi_<id>`` that
    samples from its policy. Each episode draws, from the Simulation's own generator, the seed of the
    match's reset and the seed of the shooter's rng, so the same seed gives the same episodes given the
    same ego actions.
    """

    def __init__(self, env: str = "push", opponents: str | Sequence = "test", seed: int = 0,
                 config: push.PushConfig | keep.KeepConfig | football.FootballConfig | None = None,
                 pool: str | Path | None = None):
        self.spec = env_spec(env)
        self.env = env
        if pool is not None and not self.spec.takes_pool:
            raise ValueError(f"pool is for env 'football' (its shooters), not {env!r}")
        if self.spec.simulator is None:
            raise ValueError(f"env {env!r} has no simulator in its description (EnvDescription.simulator)")
        seeds = np.random.SeedSequence(int(seed)).spawn(2)
        batch_seed = int(seeds[0].generate_state(1)[0])
        self._core = self.spec.resolve_simulator()(self.spec, opponents, batch_seed, config, pool)
        self.opponents = self._core.opponents
        if hasattr(self._core, "pool"):
            self.pool = self._core.pool
        self._opponent_rng = np.random.default_rng(seeds[1])
        self.episode = -1
        self.t = 0
        self.opponent: push.Defender | keep.Puller | football_shooters.Shooter | None = None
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
        return self._core.episode_length

    @property
    def dt(self) -> float:
        """Sim seconds per step (Football: gfootball's 100 physics steps per second of play)."""
        return self._core.dt

    def start_episode(self) -> tuple[int, str, np.ndarray]:
        """Begin the next episode: (episode id counting from 0, opponent label, first ego obs (obs_dim,))."""
        self.episode += 1
        if self.opponents:
            self.opponent = self.opponents[int(self._opponent_rng.integers(len(self.opponents)))]
        else:  # Keep's test: a new random opponent
            self.opponent = self._core.new_opponent(self._opponent_rng)
        ego, self._opp_obs = self._core.reset(self.opponent)
        self.t = 0
        self._done = False
        return self.episode, self.opponent.label, ego

    def step(self, ego_action) -> tuple[np.ndarray, tuple, float, bool]:
        """(next ego obs, joint action, reward, done) for one ego action.

        Push: an int action; the joint action is (ego action, opponent action). Keep: a force of shape (2,)
        within the action bound; the joint action is (ego force x, y, opponent force x, y). Football: an int
        goalkeeper action in 0..11; the joint action is (goalkeeper action, shooter action); the reward is
        the goalkeeper's (+-1 at a round's end, else 0).
        """
        if self._done:
            raise RuntimeError("no episode in progress; call start_episode()")
        ego, joint, reward, done, self._opp_obs = self._core.step(ego_action, self.opponent, self._opp_obs)
        self.t += 1
        self._done = done
        return ego, joint, reward, self._done

    def close(self) -> None:
        """Release the football engine (nothing to release for Push and Keep)."""
        self._core.close()


def make_actor(learner: dqn.DQN | ppo.PPO) -> dqn.Actor | ppo.Actor:
    """The learner's chooser of one action for one observation and its representation."""
    return ppo.Actor(learner) if isinstance(learner, ppo.PPO) else dqn.Actor(learner)


def evaluate_in_process(learner, sim: Simulation, episodes: int, epsilon: float = 0.0,
                        rng: np.random.Generator | None = None,
                        observe: Callable[[int, str, int, np.ndarray], None] | None = None) -> list[float]:
    """Returns of ``episodes`` episodes of ``learner`` (a DQN on Push, a PPO on Keep or Football) in
    ``sim``, one phi step per observation.

    Exactly what the graph computes: the encoder steps phi once per observation (float32), the agent acts on
    the observation and that representation (PPO: the policy's mean, clipped to the action bound, or its
    most probable discrete action; epsilon applies to DQN only); returns are float sums in step order.
    ``observe(episode, opponent, step, z)`` sees each representation as the encoder would publish it.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    stepper = make_stepper(learner.phi) if learner.phi is not None else None
    actor = make_actor(learner)
    returns = []
    for _ in range(episodes):
        _, opponent, obs = sim.start_episode()
        state, total = None, 0.0
        for t in range(sim.episode_length + 1):
            obs32 = np.asarray(obs, dtype=np.float32)
            z = None
            if stepper is not None:
                z, state = stepper.step(obs32, state)
                if observe is not None:
                    observe(len(returns), opponent, t, z)
            if t == sim.episode_length:
                break
            action = actor.act(obs32, z, epsilon, rng)
            obs, _, reward, _ = sim.step(action)
            total += reward
        returns.append(total)
    return returns


__all__ = ["Simulation", "env_spec", "evaluate_in_process", "parse_opponents"]
