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
