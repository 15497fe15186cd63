"""The one fitting routine of phi, shared by online training (live topics) and offline training (bags).

    from mpr_ros.episodes import Episode
    from mpr_ros.fit import FitConfig, fit, write_checkpoint
    result = fit(episodes, FitConfig(epochs=20), start="runs/.../checkpoint.safetensors")
    write_checkpoint("phi_1.safetensors", result)

Input: complete episodes, each an ``Episode``: the ego's observation history (T+1, obs_dim), the ego's
actions (T,), the opponent's actions (T,) and the opponent's label ("d=0.3"); for an env of continuous
actions (Keep) the actions are (T, action_size) floats instead. The trainer node assembles them from the
observation / joint_action / episode topics; msg_bridge.bag.load_episodes from bags. Nothing here knows ROS.

The env's facts come from its description (``spec``, an ``mpr_ros.envs.EnvDescription``; None: Push's
discrete tables of ``FitConfig.num_ego_actions`` x ``num_opponent_actions`` and a DQN's LSTM phi):
whether its actions are discrete, their bounds, its d2 estimator and its learner.

Steps (paper, "Policy Distance Estimation" and Algorithm 1, lines 2-8 and the phi update):
1. Group the episodes by opponent label (labels sorted, so the order is the same for the same set).
2. One joint-action table f^i per label (``distance.joint_action_table``) and the d2 matrix of symmetric KL
   between them (``distance.kl_d2_matrix``). Continuous actions (Keep): the set of (a, a_o) samples per label
   and the d2 matrix of sliced Wasserstein between them (the description's d2, ``distance.sw_d2_matrix``),
   as the Keep study computes it: each agent's force divided by its bound (the Box's), ``num_projections``
   random unit projections drawn once from ``default_rng(seed)``.
   Which episodes: the paper estimates f^i from episodes sampled with a *fixed* ego policy (a uniformly random
   ego for MPR-NoRS; the current epsilon-greedy ego for MPR-RS). ``fit`` takes them from ``sampling_episodes``
   when given, otherwise from ``episodes`` themselves. Online, those are the buffered episodes of the running
   graph: the ego is agent_node with the checkpoint's Q-network, which the trainer never changes, so the ego
   policy is fixed up to the representation it reads (phi changes at each refit, as the ego changes between
   MPR-RS re-estimates). Offline (trainer_node --bags), the bags' episodes play that role.
3. Fit phi (starting from the checkpoint's phi when given: its LSTM for a DQN checkpoint, its GRU for a
   PPO one; fresh, the description's learner's: 'dqn' -> LSTM, 'ppo' -> GRU of PPOConfig's sizes) with
   ``representation.batch_metric_loss`` for ``epochs`` epochs. An epoch is ceil(N / batch_size) Adam
   steps; each step draws ``batch_size`` episodes uniformly with replacement and pairs episode k with
   episode k+1 of the batch (uniform pairs, as the study does); the loss applies to the last
   ``loss_steps`` steps of each history (every step, as in the study, with 0).
4. Report per epoch the mean training loss and the Spearman rank correlation (``scipy.stats.spearmanr``)
   between ||phi(h^i) - phi(h^j)|| of final-step representations and d2(label_i, label_j), over the pairs of
   episodes of different labels (all of them, or ``correlation_pairs`` drawn uniformly when there are more).
   ``correlations[0]`` is the starting phi's.
5. Reference representation per label: the mean of its episodes' representations over the last
   ``reference_steps`` steps (1: the final step), which encoder_node compares against for the
   nearest-known-opponent readout.

``write_checkpoint`` writes a checkpoint that encoder_node and agent_node load unchanged: the metadata keys of
the study's checkpoint (env, method, seed, dqn, obs_labels, opponents, d2, reference_representations), the
fitted ``phi.*`` tensors and the starting checkpoint's ``q.*`` tensors, plus a ``fit`` entry with the report
and ``spec``, the env's spec dict.
For a PPO phi (Keep) the keys of the Keep study's checkpoint: ppo instead of dqn, action_labels and
action_bound, and the starting checkpoint's policy.*, value.* and log_std tensors. Without a starting
checkpoint (or with ``representation_only``) the output is representation-only: no policy weights, marked
``representation_only`` in its metadata; encoder_node loads it, agent_node refuses it.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, ClassVar, Mapping, Sequence

import numpy as np
import torch

from mpr_ros.checkpoint import load_checkpoint, save_checkpoint
from mpr_ros.distance import (DEFAULT_NUM_PROJECTIONS, DEFAULT_PSEUDO_COUNT, joint_action_table, kl_d2_matrix,
                              random_projections)
from mpr_ros.encoder import Phi, PhiGRU
from mpr_ros.envs import env_spec, spec_dict
from mpr_ros.episodes import Episode
from mpr_ros.learners.dqn import DQNConfig
from mpr_ros.learners.ppo import PPOConfig
from mpr_ros.representation import PhiConfig, StoredFlat, batch_metric_loss, l2_distance, metric_loss


@dataclass(frozen=True)
class FitConfig(StoredFlat):
    """Hyperparameters of one fit of phi; defaults follow the study (DQNConfig) where it has a value."""

    PHI_KEYS: ClassVar[Mapping[str, str]] = {name: name for name in PhiConfig.__dataclass_fields__}
    """Stored under PhiConfig's own names: phi is the only network a fit trains, so they are unambiguous."""

    epochs: int = 20
    """Passes over the episodes; one pass is ceil(N / batch_size) Adam steps."""
    batch_size: int = 64
    """Episodes per Adam step, paired k with k+1 (paper: shared batch of 64)."""
    seed: int = 0
    """Seeds the batch sampling, the correlation pairs and a fresh phi's initial weights."""
    num_ego_actions: int = 5
    """Ego actions, the rows of a joint-action table (Push: 5)."""
    num_opponent_actions: int = 5
    """Opponent actions, the columns of a joint-action table (Push: 5)."""
    pseudo_count: float = DEFAULT_PSEUDO_COUNT
    """Additive smoothing of the joint-action tables before the KL (distance.py)."""
    reference_steps: int = 1
    """Final steps averaged into each label's reference representation (1: the final step)."""
    num_projections: int = DEFAULT_NUM_PROJECTIONS
    """Continuous actions: random projections of the sliced Wasserstein d2 (the Keep study's default)."""
    correlation_pairs: int = 20000
    """At most this many cross-label episode pairs enter the rank correlation (drawn uniformly)."""
    loss_steps: int = 1
    """The metric loss applies to the last ``loss_steps`` representations of each history (0: every step,
    as the study does). Default 1, the final step: the early steps cannot tell the opponents apart, and
    their targets drown the signal of the late ones."""
    phi: PhiConfig = field(default_factory=PhiConfig)
    """phi's Adam step size, and the sizes of a fresh LSTM phi (no starting checkpoint, a 'dqn' env); a
    checkpoint's phi keeps its own sizes. A fresh GRU phi (a 'ppo' env) has PPOConfig's hidden size, as
    the study's, and this embedding_dim. The fit trains with the metric loss only: triplet_margin is
    unused."""


@dataclass
class FitResult:
    """What one fit produced, and its report."""

    phi: Phi
    """The fitted encoder (eval mode)."""
    labels: list[str]
    """Opponent labels, sorted; the row order of d2, tables and reference_representations."""
    tables: np.ndarray | None
    """Joint-action count tables (K, A, A_o); None for continuous actions (d2 from samples)."""
    d2: np.ndarray
    """Symmetric-KL distances between the labels' tables (K, K); continuous actions: sliced Wasserstein
    between the labels' (a, a_o) samples."""
    reference_representations: np.ndarray
    """Mean final-step representation per label (K, D)."""
    losses: list[float]
    """Mean metric loss of each epoch's Adam steps (on random batches: noisy)."""
    eval_losses: list[float]
    """Metric loss on one fixed set of uniformly drawn episode pairs: before training, then after each
    epoch."""
    correlations: list[float]
    """Spearman correlation of embedding distances with d2: before training, then after each epoch."""
    episodes_per_label: dict[str, int]
    """Episodes fitted on, per label."""
    config: FitConfig
    """The hyperparameters used."""
    start_tensors: dict[str, torch.Tensor] = field(default_factory=dict)
    """The starting checkpoint's tensors (its q.* go into the written checkpoint)."""
    start_metadata: dict = field(default_factory=dict)
    """The starting checkpoint's metadata (env, method, seed, dqn or ppo, obs_labels carry over)."""
    spec: object = None
    """The env's description the fit used (None: Push's discrete defaults)."""
    wall_s: float = 0.0
    """Seconds the fit took."""

    def report(self) -> dict:
        """The fit as JSON-ready scalars (checkpoint metadata, logs)."""
        return {"epochs": self.config.epochs, "losses": [round(x, 8) for x in self.losses],
                "eval_losses": [round(x, 8) for x in self.eval_losses],
                "correlations": [round(x, 6) for x in self.correlations],
                "episodes_per_label": dict(self.episodes_per_label), "wall_s": round(self.wall_s, 3),
                "config": self.config.to_dict()}


# --- input checks ---------------------------------------------------------------------------

def _continuous(spec) -> bool:
    """Whether the description's joint actions are continuous (None: Push's discrete ones)."""
    return spec is not None and not (spec.action_space.discrete and spec.opponent_action_space.discrete)


def action_sizes(spec) -> tuple[int, int] | None:
    """(ego values, opponent values) of one joint action of a continuous env; None for discrete actions
    (and for spec None): what EpisodeAssembler and the bag reader take."""
    if not _continuous(spec):
        return None
    return spec.action_space.size, spec.opponent_action_space.size


def check_episodes(episodes: Sequence[Episode], what: str = "episodes", spec=None) -> list[Episode]:
    """Episodes as float32/int64 arrays of consistent shape, or a ValueError naming the first bad one.

    spec: the env's description; for continuous actions they are (T, size) float32 arrays of the Box sizes.
    """
    continuous = _continuous(spec)
    if isinstance(episodes, Episode):
        raise ValueError(f"{what} must be a list of Episode, got a single Episode")
    out, shape = [], None
    for i, ep in enumerate(episodes):
        name = f"{what}[{i}]" + (f" (episode id {ep.episode_id})" if getattr(ep, "episode_id", None)
                                 is not None else "")
        if not isinstance(ep, Episode):
            raise ValueError(f"{name} is a {type(ep).__name__}, expected an mpr_ros.episodes.Episode")
        if not isinstance(ep.label, str) or not ep.label.strip():
            raise ValueError(f"{name} has no opponent label (got {ep.label!r}); every episode needs the "
                             f"label of the opponent it was played against")
        obs = np.asarray(ep.obs, dtype=np.float32)
        actions = np.asarray(ep.actions)
        opp = np.asarray(ep.opponent_actions)
        if obs.ndim != 2 or obs.shape[0] < 2 or obs.shape[1] < 1:
            raise ValueError(f"{name}: observations must have shape (T+1, obs_dim) with T >= 1, "
                             f"got {obs.shape}")
        horizon = obs.shape[0] - 1
        if continuous:
            for field_name, arr, space in (("actions", actions, spec.action_space),
                                           ("opponent_actions", opp, spec.opponent_action_space)):
                size = space.size
                if arr.shape != (horizon, size):
                    raise ValueError(f"{name}: {field_name} must have shape ({horizon}, {size}) for "
                                     f"{horizon + 1} observations and continuous actions of {size} values, "
                                     f"got {arr.shape}")
                if not np.all(np.isfinite(arr.astype(np.float64))):
                    raise ValueError(f"{name}: {field_name} hold NaN or inf")
        for field_name, arr in (() if continuous else (("actions", actions), ("opponent_actions", opp))):
            if arr.shape != (horizon,):
                raise ValueError(f"{name}: {field_name} must have shape ({horizon},) for {horizon + 1} "
                                 f"observations, got {arr.shape}")
            if arr.size and not np.all(np.equal(np.mod(arr, 1), 0)):
                raise ValueError(f"{name}: {field_name} must be integers (discrete actions)")
        if not np.all(np.isfinite(obs)):
            raise ValueError(f"{name}: observations hold NaN or inf")
        if shape is None:
            shape = obs.shape
        elif obs.shape != shape:
            raise ValueError(f"{name}: observations have shape {obs.shape}, but {what}[0] has {shape}; "
                             f"all episodes of one fit must have the same length and obs_dim")
        dtype = np.float32 if continuous else np.int64
        out.append(Episode(obs, actions.astype(dtype), opp.astype(dtype), ep.label.strip(),
                           ep.episode_id, ep.ret))
    return out


def group_by_label(episodes: Sequence[Episode]) -> dict[str, list[int]]:
    """Indices of the episodes of each label, labels sorted."""
    groups: dict[str, list[int]] = {}
    for i, ep in enumerate(episodes):
        groups.setdefault(ep.label, []).append(i)
    return dict(sorted(groups.items()))


def sample_scale(spec) -> np.ndarray:
    """Per-dimension scale of the (a, a_o) samples of a continuous env: the largest |bound| of each value of
    each agent's Box, one per label (Keep: the keeper's max_force, the puller's MAX_OPPONENT_FORCE,
    as the Keep study scales them); a discrete agent's action values are not scaled."""
    out = []
    for space in (spec.action_space, spec.opponent_action_space):
        if space.discrete:
            out += [1.0] * space.size
            continue
        low, high = space.bounds()
        out += np.maximum(np.abs(low), np.abs(high)).tolist()
    return np.asarray(out, dtype=np.float64)


def estimate_d2(episodes: Sequence[Episode], labels: Sequence[str], config: FitConfig = FitConfig(),
                spec=None) -> tuple[np.ndarray | None, np.ndarray]:
    """Joint-action tables (K, A, A_o) per label and their d2 (K, K), from the given (sampling) episodes.

    Continuous actions (spec's): (None, d2) with d2 the description's sliced Wasserstein between each label's
    (a, a_o) samples, scaled by sample_scale, along num_projections projections drawn from the seed.
    """
    groups = group_by_label(episodes)
    missing = [lab for lab in labels if lab not in groups]
    if missing:
        raise ValueError(f"no sampling episodes for opponent label(s) {missing}; d2 needs each label's "
                         f"joint actions")
    if _continuous(spec):
        samples = [np.concatenate([np.concatenate([episodes[i].actions, episodes[i].opponent_actions], axis=1)
                                   for i in groups[lab]]) for lab in labels]
        projections = random_projections(samples[0].shape[1], config.num_projections,
                                         np.random.default_rng(config.seed))
        return None, np.asarray(spec.d2(samples, projections, sample_scale(spec)), dtype=np.float64)
    num_ego, num_opp = config.num_ego_actions, config.num_opponent_actions
    if spec is not None:
        num_ego, num_opp = spec.action_space.n, spec.opponent_action_space.n
    tables = []
    for lab in labels:
        eps = [episodes[i] for i in groups[lab]]
        try:
            tables.append(joint_action_table(np.concatenate([e.actions for e in eps]),
                                             np.concatenate([e.opponent_actions for e in eps]),
                                             num_ego, num_opp))
        except ValueError as e:
            raise ValueError(f"episodes of opponent {lab!r}: {e}") from e
    tables = np.stack(tables)
    d2 = kl_d2_matrix if spec is None else spec.d2
    return tables, d2(tables, config.pseudo_count)


# --- starting point -------------------------------------------------------------------------

def phi_from_checkpoint(tensors: dict[str, torch.Tensor], metadata: dict, obs_dim: int) -> Phi | PhiGRU:
    """The checkpoint's phi, rebuilt with the sizes of its config: a PPO checkpoint's (metadata 'ppo') GRU,
    a DQN checkpoint's LSTM; ValueError when it has none."""
    phi_tensors = {k[4:]: v for k, v in tensors.items() if k.startswith("phi.")}
    if not phi_tensors:
        raise ValueError(f"the starting checkpoint (method {metadata.get('method')!r}) has no phi.* tensors")
    has_head = any(k.startswith("action_head.") for k in phi_tensors)
    num_opp = phi_tensors["action_head.weight"].shape[0] if has_head else None
    if "ppo" in metadata:
        ppo = PPOConfig.from_dict(metadata["ppo"]).phi
        phi = PhiGRU(obs_dim, ppo.hidden_size, ppo.embedding_dim, num_opp)
    else:
        dqn = DQNConfig.from_dict(metadata.get("dqn", {})).phi
        phi = Phi(obs_dim, dqn.hidden_size, 2, dqn.embedding_dim, num_opp)
    try:
        phi.load_state_dict(phi_tensors)
    except RuntimeError as e:
        raise ValueError(f"the starting checkpoint's phi does not fit observations of size {obs_dim}: {e}") \
            from e
    return phi


def _load_start(start) -> tuple[dict, dict]:
    if start is None:
        return {}, {}
    if isinstance(start, (str, Path)):
        return load_checkpoint(Path(start))
    tensors, metadata = start
    return dict(tensors), dict(metadata)


# --- the fit --------------------------------------------------------------------------------

@torch.no_grad()
def final_representations(phi: Phi, obs: torch.Tensor, steps: int = 1, chunk: int = 256) -> np.ndarray:
    """Mean of phi's representations over the last ``steps`` steps of each history: (N, D)."""
    out = []
    for i in range(0, obs.shape[0], chunk):
        z, _ = phi(obs[i:i + chunk])
        out.append(z[:, -steps:].mean(dim=1))
    return torch.cat(out).numpy()


def rank_correlation(z: np.ndarray, label_idx: np.ndarray, d2: np.ndarray,
                     pairs: tuple[np.ndarray, np.ndarray]) -> float:
    """Spearman correlation of ||z_i - z_j|| with d2 over the given episode pairs."""
    from scipy.stats import spearmanr

    i, j = pairs
    dist = l2_distance(torch.as_tensor(z[i]), torch.as_tensor(z[j])).numpy()
    target = d2[label_idx[i], label_idx[j]]
    if np.ptp(target) == 0 or np.ptp(dist) == 0:
        return float("nan")
    return float(spearmanr(dist, target).statistic)


def cross_label_pairs(label_idx: np.ndarray, max_pairs: int, rng: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i < j) of episodes of different labels: all of them, or max_pairs drawn uniformly."""
    i, j = np.triu_indices(len(label_idx), k=1)
    keep = label_idx[i] != label_idx[j]
    i, j = i[keep], j[keep]
    if len(i) > max_pairs:
        pick = rng.choice(len(i), size=max_pairs, replace=False)
        i, j = i[pick], j[pick]
    return i, j


def fit(episodes: Sequence[Episode], config: FitConfig = FitConfig(), start=None,
        sampling_episodes: Sequence[Episode] | None = None,
        progress: Callable[[int, float, float], None] | None = None, spec=None) -> FitResult:
    """Estimate d2 per opponent label and fit phi to it with the metric loss (module docstring).

    episodes: complete episodes with opponent labels, at least 2 labels.
    start: a checkpoint path, or (tensors, metadata) from load_checkpoint, or None (a fresh phi).
    sampling_episodes: the episodes the joint-action tables come from (default: ``episodes``).
    progress(epoch, loss, correlation) is called after each epoch.
    spec: the env's description (mpr_ros.envs.env_spec(name)): its action spaces choose the d2 estimator
    and the episodes' action shapes, its learner a fresh phi; None: Push's discrete defaults (FitConfig).
    """
    t0 = time.perf_counter()
    for name in ("epochs", "batch_size", "reference_steps", "correlation_pairs"):
        if getattr(config, name) < 1:
            raise ValueError(f"FitConfig.{name} must be >= 1, got {getattr(config, name)}")
    if config.loss_steps < 0:
        raise ValueError(f"FitConfig.loss_steps must be >= 0, got {config.loss_steps}")
    if not config.phi.learning_rate > 0:
        raise ValueError(f"FitConfig.phi.learning_rate must be > 0, got {config.phi.learning_rate}")
    episodes = check_episodes(episodes, spec=spec)
    if not episodes:
        raise ValueError("no episodes to fit on")
    groups = group_by_label(episodes)
    if len(groups) < 2:
        raise ValueError(f"fitting phi needs episodes of at least 2 opponent labels (d2 is a distance "
                         f"between opponents), got {len(groups)}: {sorted(groups)}")
    labels = list(groups)
    sampling = episodes if sampling_episodes is None else check_episodes(sampling_episodes,
                                                                         "sampling_episodes", spec)
    tables, d2 = estimate_d2(sampling, labels, config, spec)

    obs_dim = episodes[0].obs.shape[1]
    start_tensors, start_metadata = _load_start(start)
    if start_tensors:
        labels_of_start = start_metadata.get("obs_labels")
        if labels_of_start is not None and len(labels_of_start) != obs_dim:
            raise ValueError(f"the starting checkpoint reads observations of {len(labels_of_start)} fields "
                             f"{labels_of_start}, the episodes have {obs_dim}")
        if spec is not None and spec.learner not in start_metadata:
            raise ValueError(f"the starting checkpoint (method {start_metadata.get('method')!r}) has no "
                             f"{spec.learner!r} config; env {spec.name!r} is learnt by {spec.learner}")
        phi = phi_from_checkpoint(start_tensors, start_metadata, obs_dim)
    elif spec is not None and spec.learner == "ppo":
        torch.manual_seed(config.seed)
        phi = PhiGRU(obs_dim, PPOConfig().phi.hidden_size, config.phi.embedding_dim)
    else:
        torch.manual_seed(config.seed)
        phi = Phi(obs_dim, config.phi.hidden_size, 2, config.phi.embedding_dim)

    rng = np.random.default_rng(config.seed)
    label_idx = np.array([labels.index(ep.label) for ep in episodes])
    obs = torch.as_tensor(np.stack([ep.obs for ep in episodes]))
    pairs = cross_label_pairs(label_idx, config.correlation_pairs, rng)
    optimizer = torch.optim.Adam(phi.parameters(), lr=config.phi.learning_rate)
    steps_per_epoch = math.ceil(len(episodes) / config.batch_size)

    eval_i = rng.integers(0, len(episodes), size=config.correlation_pairs)
    eval_j = (eval_i + rng.integers(1, len(episodes), size=config.correlation_pairs)) % len(episodes)
    eval_target = torch.as_tensor(d2[label_idx[eval_i], label_idx[eval_j]], dtype=torch.float32)

    @torch.no_grad()
    def evaluate() -> tuple[float, float]:
        phi.eval()
        z, _ = phi(obs)
        window = z[:, -config.loss_steps:] if config.loss_steps else z
        loss = metric_loss(window[eval_i], window[eval_j], eval_target).item()
        return loss, rank_correlation(z[:, -1].numpy(), label_idx, d2, pairs)

    eval_loss, correlation = evaluate()
    eval_losses, correlations, losses = [eval_loss], [correlation], []
    for epoch in range(1, config.epochs + 1):
        phi.train()
        total = 0.0
        for _ in range(steps_per_epoch):
            idx = rng.integers(0, len(episodes), size=config.batch_size)
            z, _ = phi(obs[idx])
            if config.loss_steps:
                z = z[:, -config.loss_steps:]
            loss = batch_metric_loss(z, label_idx[idx], d2)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item()
        losses.append(total / steps_per_epoch)
        eval_loss, correlation = evaluate()
        eval_losses.append(eval_loss)
        correlations.append(correlation)
        if progress is not None:
            progress(epoch, losses[-1], correlations[-1])

    z_ref = final_representations(phi, obs, config.reference_steps)
    reference = np.stack([z_ref[label_idx == k].mean(axis=0) for k in range(len(labels))])
    return FitResult(phi=phi, labels=labels, tables=tables, d2=d2, reference_representations=reference,
                     losses=losses, eval_losses=eval_losses, correlations=correlations,
                     episodes_per_label={lab: len(ix) for lab, ix in groups.items()}, config=config,
                     start_tensors=start_tensors, start_metadata=start_metadata, spec=spec,
                     wall_s=time.perf_counter() - t0)


def nearest_labels(result: FitResult, episodes: Sequence[Episode]) -> list[str]:
    """For each episode, the label whose reference representation is nearest to the episode's final-step
    representations (averaged over ``reference_steps``, as the references are): the readout encoder_node
    gives, computed offline (e.g. for episodes of an opponent the fit has not seen)."""
    episodes = check_episodes(episodes, spec=result.spec)
    if not episodes:
        return []
    obs = torch.as_tensor(np.stack([ep.obs for ep in episodes]))
    z = final_representations(result.phi, obs, result.config.reference_steps)
    dist = np.linalg.norm(z[:, None, :] - result.reference_representations[None], axis=-1)
    return [result.labels[k] for k in dist.argmin(axis=1)]


# --- the checkpoint -------------------------------------------------------------------------

def checkpoint_contents(result: FitResult, env: str | None = None, obs_labels: Sequence[str] | None = None,
                        seed: int | None = None, representation_only: bool = False,
                        sources: Sequence[str] | None = None) -> tuple[dict[str, torch.Tensor], dict]:
    """(tensors, metadata) of the checkpoint for a fit: the study's keys and the new phi.*, with the starting
    checkpoint's learner. An LSTM phi (DQN) keeps the start's q.*; a GRU phi (PPO) keeps its policy.*,
    value.* and log_std, its other metadata keys (Football's pool) and the Keep study checkpoint's
    action_labels and action_bound. ``spec`` holds the env's spec dict (mpr_ros.envs.spec_dict, the fit's
    opponent labels), so that readers need no env code.

    representation_only (or a start without policy weights, e.g. a fresh phi): no policy tensors, and
    ``representation_only: true`` in the metadata: phi, references, d2, labels and spec, which encoder_node
    loads and agent_node refuses.

    env, obs_labels and seed default to the starting checkpoint's (required when there is none). ``sources``:
    the robots (bridges) whose episodes were fitted, listed as ``sources`` (a fleet's trainer says them).
    """
    meta0 = result.start_metadata
    env = env if env is not None else meta0.get("env")
    obs_labels = list(obs_labels) if obs_labels is not None else meta0.get("obs_labels")
    if env is None or obs_labels is None:
        raise ValueError("without a starting checkpoint, write_checkpoint needs env and obs_labels")
    if len(obs_labels) != result.phi.obs_dim:
        raise ValueError(f"obs_labels {list(obs_labels)} do not match phi's obs_dim {result.phi.obs_dim}")
    spec = result.spec if result.spec is not None and result.spec.name == env else env_spec(env)
    if tuple(obs_labels) != spec.obs_labels:
        raise ValueError(f"obs_labels {list(obs_labels)} are not env {env!r}'s {list(spec.obs_labels)}")
    if isinstance(result.phi, PhiGRU):
        kind, method = "ppo", "ppo+mpr-nors"
        config = dict(meta0.get("ppo", {})) or PPOConfig(phi=dataclasses.replace(
            PPOConfig().phi, hidden_size=result.phi.gru.hidden_size,
            embedding_dim=result.phi.embedding_dim)).to_dict()
        carried = {k: v for k, v in meta0.items()
                   if k not in ("fit", "spec", "representation_only", "sources")}
        actions = {"action_labels": list(meta0.get("action_labels", spec.action_labels)),
                   "action_bound": meta0.get("action_bound", spec.action_bound)}
        tensors = {k: v for k, v in result.start_tensors.items() if not k.startswith("phi.")}
    else:
        kind, method = "dqn", "dqn+mpr-nors"
        config = dict(meta0.get("dqn", {})) or DQNConfig(phi=PhiConfig(
            hidden_size=result.phi.lstm.hidden_size, embedding_dim=result.phi.embedding_dim)).to_dict()
        carried, actions = {}, {}
        tensors = {k: v for k, v in result.start_tensors.items() if k.startswith("q.")}
    representation_only = representation_only or not tensors
    if representation_only:
        tensors = {}
    tensors.update({f"phi.{k}": v for k, v in result.phi.state_dict().items()})
    metadata = {
        **carried,
        "env": env,
        "method": meta0.get("method", method),
        "seed": int(seed if seed is not None else meta0.get("seed", result.config.seed)),
        kind: config,
        "obs_labels": list(obs_labels),
        **actions,
        "opponents": list(result.labels),
        "d2": result.d2.tolist(),
        "reference_representations": result.reference_representations.tolist(),
        "fit": result.report(),
        "spec": spec_dict(spec, result.labels),
    }
    if representation_only:
        metadata["representation_only"] = True
    if sources is not None:
        metadata["sources"] = list(sources)
    return tensors, metadata


def write_checkpoint(path: Path | str, result: FitResult, env: str | None = None,
                     obs_labels: Sequence[str] | None = None, seed: int | None = None,
                     representation_only: bool = False, sources: Sequence[str] | None = None) -> Path:
    """Write the fit's checkpoint atomically (checkpoint.save_checkpoint); returns the absolute path."""
    tensors, metadata = checkpoint_contents(result, env, obs_labels, seed, representation_only, sources)
    path = Path(path).absolute()
    save_checkpoint(path, tensors, metadata)
    return path
