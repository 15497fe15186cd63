"""A checkpoint as a running policy, ROS-free: load it into a DQN (Push) or a PPO (Keep, Football), step
phi, name the nearest opponent.

The encoder and agent nodes are thin wrappers around these functions.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mpr_ros.checkpoint import CheckpointError, load_checkpoint, load_checkpoint_bytes
from mpr_ros.encoder import Phi, PhiGRU, make_stepper
from mpr_ros.envs import SpecError, checkpoint_spec, describe_spec, env_names, spec_dict, spec_identity
from mpr_ros.fit import phi_from_checkpoint
from mpr_ros.learners.dqn import DQN, DQNConfig
from mpr_ros.learners.ppo import PPO, PPOConfig
from mpr_ros.methods import get_method
from mpr_ros.simulation import Simulation, env_spec, evaluate_in_process

SHIPPED_CHECKPOINT: Path = env_spec("push").shipped_checkpoint
"""The small checkpoint the package ships (mpr_ros/data/README.md says how it was made)."""
REQUIRED_METADATA = ("env", "method", "obs_labels", "opponents")
REPRESENTATION_ONLY = ("representation-only checkpoint: no policy; use agent_node's policy parameter or a "
                       "full checkpoint (phi and the learner's policy weights); encoder_node reads this one")


def default_checkpoint(env: str = "") -> Path:
    """What a node loads when its ``checkpoint`` is empty: the checkpoint shipped for ``env`` (Push's when no
    env is named); ValueError naming the env when it ships none."""
    if not env:
        return SHIPPED_CHECKPOINT
    try:
        shipped = env_spec(env).shipped_checkpoint
    except ValueError:  # not a built-in or registered env: a user env's spec lives in its checkpoints
        shipped = None
    if shipped is None:
        raise ValueError(f"checkpoint is empty and env {env!r} ships none (push, keep and football do): give "
                         f"checkpoint:=<a {env} checkpoint>")
    return Path(shipped)


def learner_metadata(spec) -> tuple[str, ...]:
    """Metadata a checkpoint of the env's learner needs: its config (dqn or ppo) and, for continuous
    actions, the action bound."""
    return (spec.learner,) + (() if spec.discrete else ("action_bound",))


def _read(path: str | Path, data: bytes | None) -> tuple[dict, dict]:
    return load_checkpoint(Path(path)) if data is None else load_checkpoint_bytes(data, str(path))


def load_learner(path: str | Path, env: str = "push", data: bytes | None = None) -> tuple[DQN | PPO, dict]:
    """(DQN (Push) or PPO (Keep, Football) with the checkpoint's weights, its metadata). CheckpointError for
    a damaged file, a representation-only checkpoint (no policy), a checkpoint of another env or with other
    observation or action labels, an oracle method's (its policy needs what the graph does not know), or
    weights that do not fit the method's networks. ``data``: the file's bytes (received, not on this disk),
    read in place of the file at ``path``, which then only names it."""
    tensors, metadata = _read(path, data)
    if metadata.get("representation_only"):
        raise CheckpointError(f"checkpoint {path}: {REPRESENTATION_ONLY}")
    spec = env_spec(env)
    missing = [k for k in REQUIRED_METADATA if k not in metadata]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks metadata {missing}")
    if metadata["env"] != env:
        raise CheckpointError(f"checkpoint {path} is for env {metadata['env']!r}, expected {env!r}")
    missing = [k for k in learner_metadata(spec) if k not in metadata]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks metadata {missing}")
    if tuple(metadata["obs_labels"]) != spec.obs_labels:
        raise CheckpointError(f"checkpoint {path} has observation labels {metadata['obs_labels']}, "
                              f"expected {list(spec.obs_labels)}")
    names = spec.action_space.names if spec.discrete else ()
    if names:  # an env that names its discrete actions (Football's goalkeeper)
        labels = metadata.get("action_labels")
        if labels is not None and tuple(labels) != names:
            raise CheckpointError(f"checkpoint {path} has action labels {labels}, expected the "
                                  f"{spec.ego_role}'s {list(names)}")
        if metadata.get("action_bound") is not None:
            raise CheckpointError(f"checkpoint {path} has action_bound {metadata['action_bound']!r}, "
                                  f"expected None ({spec.display_name}'s actions are discrete)")
    try:
        method = get_method(metadata["method"])
    except ValueError as e:
        raise CheckpointError(f"checkpoint {path} does not fit method {metadata['method']!r}: {e}") from e
    if method.oracle:
        told = ", ".join(metadata.get("told_labels", []))
        raise CheckpointError(f"checkpoint {path}: method {method.name!r} is an oracle: its policy takes "
                              f"what it is told of the opponent ({told}) in place of phi's representation, "
                              f"and only a study knows that, so agent_node cannot run it")
    try:
        ego, opponent = spec.action_space, spec.opponent_action_space
        if spec.learner == "ppo":
            config = PPOConfig.from_dict(metadata["ppo"])
            bound = None if spec.discrete else float(metadata["action_bound"])
            learner = PPO(len(spec.obs_labels), ego.n if ego.discrete else ego.size,
                          opponent.n if opponent.discrete else opponent.size, bound, method, config)
        else:
            config = DQNConfig.from_dict(metadata["dqn"])
            learner = DQN(len(spec.obs_labels), ego.n, opponent.n, method, config)
        learner.load_state_dict(tensors)
    except (ValueError, TypeError, RuntimeError, KeyError) as e:
        raise CheckpointError(f"checkpoint {path} does not fit method {metadata['method']!r}: {e}") from e
    refs = metadata.get("reference_representations")
    if refs is not None:
        arr = np.asarray(refs, dtype=np.float64)
        expected = (len(metadata["opponents"]), config.phi.embedding_dim)
        if arr.shape != expected or not np.all(np.isfinite(arr)):
            raise CheckpointError(f"checkpoint {path}: reference_representations of shape {arr.shape}, "
                                  f"expected {expected} finite values")
    for net in (learner.q,) if spec.learner == "dqn" else (learner.policy, learner.value):
        net.eval()
    if learner.phi is not None:
        learner.phi.eval()
    return learner, metadata


def load_encoder(path: str | Path, env: str | None = None, novelty_threshold: float | None = None,
                 data: bytes | None = None) -> tuple["EpisodeEncoder", dict]:
    """(an EpisodeEncoder of the checkpoint's phi, the checkpoint's spec dict) from the checkpoint alone: no
    env code, any spec, a full or a representation-only checkpoint. The spec is the checkpoint's ``spec``
    (or, for a checkpoint written before specs travelled, its registered env's). ``env``, when given, must
    be the spec's name and, when registered, have its identity. CheckpointError naming what is wrong (a
    damaged file, a malformed spec, another env, observation labels other than the spec's, no phi, no or
    misshapen references). ``data``: the file's bytes, as for load_learner."""
    tensors, metadata = _read(path, data)
    try:
        spec = checkpoint_spec(metadata, f"checkpoint {path}")
    except SpecError as e:
        raise CheckpointError(str(e)) from None
    missing = [k for k in REQUIRED_METADATA if k not in metadata]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks metadata {missing}")
    if env:
        if env != spec["name"]:
            raise CheckpointError(f"checkpoint {path} is of env spec {describe_spec(spec)}, not of env "
                                  f"{env!r}")
        if env in env_names():
            registered = spec_dict(env_spec(env))
            if spec_identity(registered) != spec_identity(spec):
                raise CheckpointError(f"checkpoint {path} is of env spec {describe_spec(spec)}, the "
                                      f"registered env {env!r} is {describe_spec(registered)}")
    if list(metadata["obs_labels"]) != list(spec["obs_labels"]):
        raise CheckpointError(f"checkpoint {path} has observation labels {metadata['obs_labels']}, its spec "
                              f"{describe_spec(spec)} has {spec['obs_labels']}")
    try:
        phi = phi_from_checkpoint(tensors, metadata, len(spec["obs_labels"]))
    except (ValueError, TypeError, KeyError) as e:
        raise CheckpointError(f"checkpoint {path} has no phi that encoder_node can run: {e}") from None
    refs = np.asarray(metadata.get("reference_representations") or [], dtype=np.float64)
    if refs.shape != (len(metadata["opponents"]), phi.embedding_dim) or not np.all(np.isfinite(refs)):
        raise CheckpointError(f"checkpoint {path}: reference_representations of shape {refs.shape}, expected "
                              f"({len(metadata['opponents'])}, {phi.embedding_dim}) finite values (one per "
                              f"opponent label)")
    return EpisodeEncoder(phi.eval(), metadata, novelty_threshold), spec


def default_novelty_threshold(metadata: dict) -> float:
    """The largest d2 between training opponents: farther than the two most different known opponents
    are from each other counts as 'nothing seen before'. phi is trained so that L2 distances equal d2."""
    d2 = np.asarray(metadata.get("d2") or [[0.0]], dtype=np.float64)
    return float(d2.max())


def nearest_opponent(z, reference_representations, labels, novelty_threshold: float
                     ) -> tuple[str, float]:
    """(label of the nearest reference, or "unknown" when farther than novelty_threshold; the distance)."""
    refs = np.asarray(reference_representations, dtype=np.float64)
    if refs.ndim != 2 or refs.shape[0] != len(labels) or refs.shape[0] == 0:
        raise ValueError(f"need one reference per label, got shape {refs.shape} for {len(labels)} labels")
    dist = np.linalg.norm(refs - np.asarray(z, dtype=np.float64).reshape(1, -1), axis=1)
    k = int(np.argmin(dist))
    label = labels[k] if dist[k] <= novelty_threshold else "unknown"
    return label, float(dist[k])


@dataclass
class Reading:
    """The nearest reference of one representation."""

    opponent: str
    distance: float
    novel: bool


class EpisodeEncoder:
    """phi, one step per observation, with the recurrent state of the current episode.

    ``source``: a phi (a representation-only checkpoint's, load_encoder) or a learner, whose phi it runs."""

    def __init__(self, source: Phi | PhiGRU | DQN | PPO | None, metadata: dict,
                 novelty_threshold: float | None = None):
        phi = source.phi if isinstance(source, (DQN, PPO)) else source
        if phi is None:
            raise CheckpointError(f"method {metadata.get('method')!r} has no phi: nothing to encode")
        self.phi = phi
        self.stepper = make_stepper(phi)
        self.metadata = metadata
        refs = metadata.get("reference_representations")
        self.references = None if refs is None else np.asarray(refs, dtype=np.float64)
        self.labels = list(metadata["opponents"])
        self.novelty_threshold = (default_novelty_threshold(metadata) if novelty_threshold is None
                                  or novelty_threshold <= 0 else float(novelty_threshold))
        self.state = None

    @property
    def embedding_dim(self) -> int:
        return self.phi.embedding_dim

    def reset(self) -> None:
        self.state = None

    def step(self, obs: np.ndarray) -> np.ndarray:
        """Representation (embedding_dim,) float32 after this observation."""
        z, self.state = self.stepper.step(np.asarray(obs, dtype=np.float32).reshape(-1), self.state)
        return z

    def nearest(self, z: np.ndarray) -> Reading | None:
        if self.references is None:
            return None
        label, dist = nearest_opponent(z, self.references, self.labels, np.inf)
        return Reading(label, dist, dist > self.novelty_threshold)


def majority(readings: dict, last_step: int, window: int) -> tuple[str | None, int, int, float | None]:
    """The launcher's per-episode readout: (readout, votes, readings counted, mean distance) over the
    readings {step: (label or "unknown", distance)} of steps last_step-window+1..last_step."""
    steps = [s for s in sorted(readings) if last_step - window < s <= last_step]
    if not steps:
        return None, 0, 0, None
    counts = Counter(readings[s][0] for s in steps)
    top = max(counts.values())
    # ties go to the label read most recently
    best = next(readings[s][0] for s in reversed(steps) if counts[readings[s][0]] == top)
    dist = sum(readings[s][1] for s in steps) / len(steps)
    return best, counts[best], len(steps), dist


def readings_in_process(learner: DQN | PPO, metadata: dict, sim: Simulation, episodes: int,
                        novelty_threshold: float | None = None, epsilon: float = 0.0
                        ) -> tuple[list[str], list[dict[int, Reading]]]:
    """(each episode's opponent label, its {step: Reading}) for ``episodes`` episodes in ``sim``: the
    encoder_node's nearest_opponent stream, computed as evaluate_in_process plays (the graph publishes
    the same)."""
    encoder = EpisodeEncoder(learner, metadata, novelty_threshold)
    opponents: list[str] = []
    readings: list[dict[int, Reading]] = []

    def observe(episode: int, opponent: str, step: int, z: np.ndarray) -> None:
        if episode == len(readings):
            opponents.append(opponent)
            readings.append({})
        readings[episode][step] = encoder.nearest(z)

    evaluate_in_process(learner, sim, episodes, epsilon, observe=observe)
    return opponents, readings


def episode_readouts(readings: list[dict[int, Reading]], window: int = 10) -> list[str | None]:
    """Each episode's readout as the launcher prints it: the majority message (label, or "unknown" when
    novel) over the episode's last ``window`` steps."""
    out = []
    for episode in readings:
        messages = {t: ("unknown" if r.novel else r.opponent, r.distance) for t, r in episode.items()}
        out.append(majority(messages, max(messages, default=0), window)[0])
    return out


def readout_report(learner: DQN | PPO, metadata: dict, test: Simulation, train: Simulation,
                   episodes: int, window: int = 10) -> dict:
    """How a checkpoint's readout names opponents, in process: ``test_readouts`` {readout: episodes} over
    ``episodes`` episodes of ``test``; over twice as many of ``train`` (its opponents labelled as the
    checkpoint's), ``train_confusion`` {true label: {readout: episodes}} and ``balanced_accuracy``, the mean
    over labels of the share of their episodes read as themselves (a constant readout scores 1 / labels)."""
    _, test_readings = readings_in_process(learner, metadata, test, episodes)
    names, train_readings = readings_in_process(learner, metadata, train, 2 * episodes)
    test_readouts = episode_readouts(test_readings, window)
    train_readouts = episode_readouts(train_readings, window)
    confusion = {label: dict(Counter(r for r, n in zip(train_readouts, names) if n == label).most_common())
                 for label in sorted(set(names))}
    recall = [counts.get(label, 0) / sum(counts.values()) for label, counts in confusion.items()]
    return {"test_readouts": dict(Counter(test_readouts).most_common()), "train_confusion": confusion,
            "balanced_accuracy": float(np.mean(recall))}
