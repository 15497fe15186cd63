"""Policy distance d2 from joint-action statistics (paper, "Policy Distance Estimation").

For discrete actions the opponent policy pi_o^i is summarised by the frequency table f^i of the
joint actions (a, a_o) seen while a *fixed* ego policy plays against it, and

    d2(i, j) = D_KL(f^i || f^j) + D_KL(f^j || f^i).

Zero counts: a cell never visited against one opponent but visited against another would make the
KL infinite. We use additive (Laplace) smoothing: every cell gets ``pseudo_count`` extra counts
before normalising. It keeps d2 finite, symmetric and zero on the diagonal, and it vanishes as the
sample count grows (200 episodes x 25 steps = 5000 samples against 25 cells in Push, so the default
pseudo-count of 1 moves a frequency by at most 0.5%).
"""
from __future__ import annotations

import numpy as np

DEFAULT_PSEUDO_COUNT = 1.0


def joint_action_table(
    ego_actions: np.ndarray,
    opponent_actions: np.ndarray,
    num_ego_actions: int,
    num_opponent_actions: int,
) -> np.ndarray:
    """Count the joint actions (a, a_o): an int64 table of shape (num_ego_actions, num_opponent_actions)."""
    ego_actions = np.asarray(ego_actions).ravel()
    opponent_actions = np.asarray(opponent_actions).ravel()
    if ego_actions.shape != opponent_actions.shape:
        raise ValueError(
            f"ego and opponent actions must pair up one to one, got {ego_actions.size} ego actions "
            f"and {opponent_actions.size} opponent actions"
        )
    for name, actions, n in (("ego", ego_actions, num_ego_actions),
                             ("opponent", opponent_actions, num_opponent_actions)):
        if actions.size and (actions.min() < 0 or actions.max() >= n):
            raise ValueError(f"{name} actions must lie in [0, {n}), got values in "
                             f"[{actions.min()}, {actions.max()}]")
    flat = ego_actions.astype(np.int64) * num_opponent_actions + opponent_actions.astype(np.int64)
    return np.bincount(flat, minlength=num_ego_actions * num_opponent_actions).reshape(
        num_ego_actions, num_opponent_actions)


def frequencies(table: np.ndarray, pseudo_count: float = DEFAULT_PSEUDO_COUNT) -> np.ndarray:
    """Smoothed joint-action frequencies f: (counts + pseudo_count) / total; every cell > 0."""
    table = np.asarray(table, dtype=np.float64)
    if pseudo_count <= 0:
        raise ValueError(f"pseudo_count must be > 0 so that every frequency is positive, got {pseudo_count}")
    if np.any(table < 0):
        raise ValueError("a joint-action table holds counts, got a negative entry")
    smoothed = table + pseudo_count
    return smoothed / smoothed.sum()


def symmetric_kl(table_i: np.ndarray, table_j: np.ndarray,
                 pseudo_count: float = DEFAULT_PSEUDO_COUNT) -> float:
    """D_KL(f^i || f^j) + D_KL(f^j || f^i) of two count tables of the same shape."""
    if np.shape(table_i) != np.shape(table_j):
        raise ValueError(f"joint-action tables differ in shape: {np.shape(table_i)} vs {np.shape(table_j)}")
    f_i, f_j = frequencies(table_i, pseudo_count), frequencies(table_j, pseudo_count)
    # sum (f_i - f_j) log(f_i / f_j) is the two KL terms added up, in one pass
    return float(np.sum((f_i - f_j) * (np.log(f_i) - np.log(f_j))))


def kl_d2_matrix(tables: np.ndarray, pseudo_count: float = DEFAULT_PSEUDO_COUNT) -> np.ndarray:
    """The d2 matrix (K, K) of symmetric KL between K count tables stacked as (K, A, A_o)."""
    tables = np.asarray(tables)
    if tables.ndim != 3:
        raise ValueError(f"expected tables stacked as (num_opponents, A, A_o), got shape {tables.shape}")
    k = tables.shape[0]
    d2 = np.zeros((k, k))
    for i in range(k):
        for j in range(i + 1, k):
            d2[i, j] = d2[j, i] = symmetric_kl(tables[i], tables[j], pseudo_count)
    return d2


# --- continuous actions: sliced Wasserstein ---------------------------------------------------
#
# For continuous actions f^i is replaced by the set y^i of (a, a_o) samples, and
#
#     d2(i, j) = SW(y^i, y^j) = 1/|Omega| sum_{sigma in Omega} W_1(sigma^T y^i, sigma^T y^j),
#
# the paper's average over a set Omega of random unit projections of 1-d Wasserstein distances. W_1 (p = 1)
# makes the average exactly the paper's formula; POT's ot.sliced_wasserstein_distance(..., p=1) on the same
# projections computes the same value (test/test_distance.py). Omega is drawn once and used for every pair
# of an estimate, so every pair is measured along the same directions.
#
# Scaling: the sample dimensions are divided by ``scale`` before projecting. Keep passes each agent's action
# bound (the keeper's max_force per axis, the puller's MAX_OPPONENT_FORCE), so every dimension lies in
# [-1, 1] and a random direction weighs the two agents' forces alike, whatever units each uses.

DEFAULT_NUM_PROJECTIONS = 100


def random_projections(dim: int, num_projections: int = DEFAULT_NUM_PROJECTIONS,
                       rng: np.random.Generator | None = None) -> np.ndarray:
    """num_projections directions uniform on the unit sphere S^{dim-1}: shape (num_projections, dim)."""
    if dim < 1 or num_projections < 1:
        raise ValueError(f"dim and num_projections must be >= 1, got {dim} and {num_projections}")
    rng = rng if rng is not None else np.random.default_rng()
    v = rng.standard_normal((num_projections, dim))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _check_samples(samples: np.ndarray, dim: int | None, name: str) -> np.ndarray:
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty (num_samples, dim) array, got shape {x.shape}")
    if dim is not None and x.shape[1] != dim:
        raise ValueError(f"{name} has {x.shape[1]} dimensions, the projections have {dim}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} holds NaN or inf")
    return x


def _sorted_projections(samples: np.ndarray, projections: np.ndarray, scale) -> np.ndarray:
    x = _check_samples(samples, projections.shape[1], "samples")
    if scale is not None:
        s = np.broadcast_to(np.asarray(scale, dtype=np.float64), (x.shape[1],))
        if not np.all(np.isfinite(s) & (s > 0)):
            raise ValueError(f"scale must be finite and > 0 per dimension, got {scale!r}")
        x = x / s
    return np.sort(x @ projections.T, axis=0)  # (num_samples, num_projections)


def _wasserstein_1_sorted(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """W_1 between the uniform empirical measures of sorted columns: (n, P) and (m, P) -> (P,)."""
    n, m = len(u), len(v)
    if n == m:
        return np.mean(np.abs(u - v), axis=0)
    # Unequal counts: integrate |F_u^-1(q) - F_v^-1(q)| over the merged quantile levels.
    levels = np.union1d(np.arange(1, n + 1) / n, np.arange(1, m + 1) / m)
    widths = np.diff(levels, prepend=0.0)
    iu = np.minimum(np.searchsorted(np.arange(1, n + 1) / n, levels, side="left"), n - 1)
    iv = np.minimum(np.searchsorted(np.arange(1, m + 1) / m, levels, side="left"), m - 1)
    return widths @ np.abs(u[iu] - v[iv])


def sliced_wasserstein(x: np.ndarray, y: np.ndarray, projections: np.ndarray, scale=None) -> float:
    """SW_1 between two sample sets (n, dim) and (m, dim) along the given unit projections (P, dim)."""
    projections = np.asarray(projections, dtype=np.float64)
    if projections.ndim != 2:
        raise ValueError(f"projections must have shape (num_projections, dim), got {projections.shape}")
    u, v = _sorted_projections(x, projections, scale), _sorted_projections(y, projections, scale)
    return float(np.mean(_wasserstein_1_sorted(u, v)))


def sw_d2_matrix(samples, projections: np.ndarray, scale=None) -> np.ndarray:
    """The d2 matrix (K, K) of sliced Wasserstein between K sample sets of (a, a_o), each (n_k, dim).

    Each set is projected and sorted once, then every pair is compared column by column.
    """
    projections = np.asarray(projections, dtype=np.float64)
    if projections.ndim != 2:
        raise ValueError(f"projections must have shape (num_projections, dim), got {projections.shape}")
    sorted_sets = [_sorted_projections(s, projections, scale) for s in samples]
    k = len(sorted_sets)
    d2 = np.zeros((k, k))
    for i in range(k):
        for j in range(i + 1, k):
            d2[i, j] = d2[j, i] = float(np.mean(_wasserstein_1_sorted(sorted_sets[i], sorted_sets[j])))
    return d2
