"""The methods of the paper's studies, by the names the paper gives them."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Method:
    """How phi is trained and used by the RL learner."""

    name: str
    """Name as in the paper, lower case: 'dqn+mpr-nors'."""
    learner: str
    """RL learner: 'dqn' or 'ppo'."""
    representation: str | None
    """phi's loss: 'metric' (MPR), 'triplet', 'action' (action prediction: DPIQN, PPO+ActPred), or None."""
    resample: bool = False
    """MPR-RS: re-estimate d2 with the current ego policy every resample period."""
    rl_into_phi: bool = False
    """Back-propagate the RL loss into phi (DPIQN only; every other method keeps phi out of it)."""


METHODS: dict[str, Method] = {m.name: m for m in (
    Method("dqn", "dqn", None),
    Method("dqn+mpr-nors", "dqn", "metric"),
    Method("dqn+mpr-rs", "dqn", "metric", resample=True),
    Method("dpiqn", "dqn", "action", rl_into_phi=True),
    Method("dqn+triplet", "dqn", "triplet"),
    Method("ppo", "ppo", None),
    Method("ppo+mpr-nors", "ppo", "metric"),
    Method("ppo+mpr-rs", "ppo", "metric", resample=True),
    Method("ppo+actpred", "ppo", "action"),
    Method("ppo+triplet", "ppo", "triplet"),
)}


def get_method(name: str) -> Method:
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; expected one of {', '.join(METHODS)}") from None
