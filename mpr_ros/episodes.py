"""Episodes, the fitting routine's input, and their assembly from per-step records and episode events.

Numpy only (no torch, no ROS): the bag library (msg_bridge.bag) and the trainer both build episodes here, and
reading a bag must not import the learner.

``Episode`` is one complete episode. ``EpisodeAssembler`` makes them from a stream of records: the trainer
node feeds it what arrives on observation, joint_action and episode; the bag reader feeds it what a bag
holds. Records of one episode may arrive in any order across topics (an observation before its
episode_start, the episode_end before the last observation, whole later episodes before its last steps):
the assembler waits for them. An episode is complete when its start and end events are in and it holds every
observation o_0..o_T and every joint action (a_t, a_o,t) for t < T, where T is the end event's step count. It
is dropped as incomplete when the bridge aborted it, or when ``max_pending`` newer episodes of its source are
waiting too. Bad records (a step out of range, a duplicate, a record for an episode already complete or
dropped) are counted by reason and dropped.

Episodes are keyed by (source, episode): each bridge of a fleet numbers its episodes from 0, so two sources'
records of one episode id are two episodes. A source whose episode_start goes back to an id below its latest
one is a bridge that started again (killed and restarted: it numbers from 0 anew): its episodes still
waiting are dropped, counted as ``episodes_abandoned`` (the one it was killed in, and any whose records will
not come now), ``source_restarts`` counts it, and its ids are free for the new run. Every record method
takes the ``source`` keyword (default "", the one source of a graph without a fleet); what a source is (a
namespace, a bridge's name) is the caller's.

Joint actions are a pair of non-negative integers (discrete actions, the default), or, with
``action_sizes=(ego_size, opponent_size)``, the ego's and the opponent's finite float vectors (continuous
actions, e.g. Keep's forces: the joint_action message's values split after ego_size).
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Episode:
    """One complete episode, as the fitting routine (mpr_ros.fit) needs it."""

    obs: np.ndarray
    """The ego's observation history o_0..o_T, shape (T+1, obs_dim)."""
    actions: np.ndarray
    """The ego's actions a_0..a_{T-1}, shape (T,), integers; continuous actions: (T, action_size) floats."""
    opponent_actions: np.ndarray
    """The opponent's actions, shape (T,), integers; continuous actions: (T, opponent_action_size) floats."""
    label: str
    """The opponent's label, e.g. "d=0.3" (Defender.label)."""
    episode_id: int | None = None
    """Where the episode came from (episode id of a graph run or a bag), for messages only."""
    ret: float | None = None
    """The ego's return, when known (the episode_end event's); fitting does not use it."""
    source: str = ""
    """The source the episode's records were assembled under (EpisodeAssembler's key)."""


@dataclass
class _Pending:
    label: str | None = None
    episode_length: int | None = None
    steps: int | None = None
    ret: float | None = None
    ended: bool = False
    obs: dict[int, np.ndarray] = field(default_factory=dict)
    joint: dict[int, tuple] = field(default_factory=dict)


Key = tuple[str, int]
"""(source, episode)."""


def _name(key: Key) -> str:
    source, episode = key
    return f"episode {episode} of {source}" if source else f"episode {episode}"


class EpisodeAssembler:
    """Collects records per (source, episode) and hands out complete ``Episode`` objects."""

    def __init__(self, obs_dim: int, max_pending: int = 16, action_sizes: tuple[int, int] | None = None):
        self.obs_dim = obs_dim
        self.action_sizes = None if action_sizes is None else (int(action_sizes[0]), int(action_sizes[1]))
        """None: discrete actions (one integer each); (ego, opponent) values of continuous actions."""
        self.max_pending = max_pending
        """Per source: a fleet's sources each keep their own window of waiting episodes."""
        self.pending: dict[Key, _Pending] = {}
        self.done: set[Key] = set()
        self.counters: Counter = Counter()
        self.completed: list[Episode] = []
        self.latest_start: dict[str, int] = {}
        """Per source, the id of its latest episode_start."""

    def _reject(self, reason: str, message: str) -> str:
        self.counters["rejected"] += 1
        self.counters[f"rejected_{reason}"] += 1
        return message

    def _get(self, key: Key) -> _Pending | None:
        if key in self.done:
            return None
        if key not in self.pending:
            waiting = [k for k in self.pending if k[0] == key[0]]
            if len(waiting) >= self.max_pending:
                self._drop(min(waiting))
            self.pending[key] = _Pending()
        return self.pending[key]

    def start(self, episode: int, label: str, episode_length: int, *, source: str = "") -> str | None:
        """An episode_start event; returns an error message when rejected."""
        key = (source, episode)
        if episode < self.latest_start.get(source, -1):
            self._restart(source)
        p = self._get(key)
        if p is None or p.label is not None:
            return self._reject("duplicate_event", f"episode_start for {_name(key)} seen before")
        if not label or episode_length < 1:
            return self._reject("bad_event", f"episode_start of {_name(key)} needs an opponent label "
                                             f"and episode_length >= 1, got {label!r}, {episode_length}")
        p.label, p.episode_length = label, episode_length
        self.latest_start[source] = episode
        bad = [t for t in p.obs if t > episode_length] + [t for t in p.joint if t >= episode_length]
        for t in bad:
            p.obs.pop(t, None)
            p.joint.pop(t, None)
            self._reject("bad_step", f"{_name(key)}: step {t} beyond episode_length {episode_length}")
        return None

    def observation(self, episode: int, step: int, values: np.ndarray, *, source: str = "") -> str | None:
        key = (source, episode)
        values = np.asarray(values, dtype=np.float32)
        if values.shape != (self.obs_dim,):
            return self._reject("wrong_length", f"observation of {_name(key)} step {step}: expected "
                                                f"{self.obs_dim} values, got {values.size}")
        p = self._get(key)
        if p is None:
            return self._reject("unknown_episode", f"observation for {_name(key)}, which has ended")
        if p.episode_length is not None and step > p.episode_length:
            return self._reject("bad_step", f"observation of {_name(key)}: step {step} > episode_length "
                                            f"{p.episode_length}")
        if step in p.obs:
            return self._reject("duplicate_step", f"observation of {_name(key)} step {step} seen before")
        p.obs[step] = values
        return self._maybe_finish(key)

    def joint_action(self, episode: int, step: int, ego, opponent, *, source: str = "") -> str | None:
        """One joint action: two integers (discrete), or the ego's and the opponent's value vectors
        (continuous, ``action_sizes``)."""
        key = (source, episode)
        if self.action_sizes is not None:
            ego = np.asarray(ego, dtype=np.float32).reshape(-1)
            opponent = np.asarray(opponent, dtype=np.float32).reshape(-1)
            if (ego.size, opponent.size) != self.action_sizes:
                want = f"{self.action_sizes[0]} + {self.action_sizes[1]}"
                got = f"{ego.size} + {opponent.size}"
                return self._reject("wrong_length", f"joint_action of {_name(key)} step {step}: "
                                                    f"expected {want} values, got {got}")
            if not (np.all(np.isfinite(ego)) and np.all(np.isfinite(opponent))):
                return self._reject("bad_action", f"joint_action of {_name(key)} step {step}: actions "
                                                  f"must be finite, got {ego}, {opponent}")
        elif ego != int(ego) or opponent != int(opponent) or ego < 0 or opponent < 0:
            return self._reject("bad_action", f"joint_action of {_name(key)} step {step}: actions must "
                                              f"be non-negative integers, got {ego}, {opponent}")
        p = self._get(key)
        if p is None:
            return self._reject("unknown_episode", f"joint_action for {_name(key)}, which has ended")
        if p.episode_length is not None and step >= p.episode_length:
            return self._reject("bad_step", f"joint_action of {_name(key)}: step {step} >= "
                                            f"episode_length {p.episode_length}")
        if step in p.joint:
            return self._reject("duplicate_step",
                                f"joint_action of {_name(key)} step {step} seen before")
        p.joint[step] = (int(ego), int(opponent)) if self.action_sizes is None else (ego, opponent)
        return self._maybe_finish(key)

    def end(self, episode: int, steps: int, status: str = "complete",
            ret: float | None = None, *, source: str = "") -> str | None:
        key = (source, episode)
        p = self.pending.get(key)
        if p is None or p.label is None:
            if key in self.done:
                return self._reject("duplicate_event", f"episode_end for {_name(key)} seen before")
            return self._reject("unknown_episode", f"episode_end for {_name(key)}, never started")
        if p.ended:
            return self._reject("duplicate_event", f"episode_end for {_name(key)} seen before")
        p.ended, p.steps, p.ret = True, steps, ret
        # Older episodes still missing records stay pending: a subscriber's executor (or a recorder's) can
        # take the episode topic a whole episode ahead of the step topics, and their last steps still come.
        if status != "complete":
            self._drop(key)
            return None
        return self._maybe_finish(key)

    def _restart(self, source: str) -> None:
        waiting = [k for k in self.pending if k[0] == source]
        for key in waiting:
            del self.pending[key]
        self.done = {k for k in self.done if k[0] != source}
        self.counters["episodes_abandoned"] += len(waiting)
        self.counters["source_restarts"] += 1

    def _drop(self, key: Key) -> None:
        self.pending.pop(key, None)
        self.done.add(key)
        self.counters["episodes_incomplete"] += 1

    def _maybe_finish(self, key: Key) -> None:
        p = self.pending[key]
        if not p.ended:
            return None
        t = p.steps
        if len(p.obs) == t + 1 and len(p.joint) == t and all(s in p.obs for s in range(t + 1)) \
                and all(s in p.joint for s in range(t)):
            if self.action_sizes is None:
                joint = np.array([p.joint[s] for s in range(t)], dtype=np.int64).reshape(t, 2)
                ego, opponent = joint[:, 0], joint[:, 1]
            else:
                ego = np.stack([p.joint[s][0] for s in range(t)]).reshape(t, self.action_sizes[0])
                opponent = np.stack([p.joint[s][1] for s in range(t)]).reshape(t, self.action_sizes[1])
            self.completed.append(Episode(np.stack([p.obs[s] for s in range(t + 1)]), ego, opponent,
                                          p.label, key[1], p.ret, key[0]))
            del self.pending[key]
            self.done.add(key)
            self.counters["episodes_complete"] += 1
        return None

    def take(self) -> list[Episode]:
        """Complete episodes assembled since the last call."""
        out, self.completed = self.completed, []
        return out
