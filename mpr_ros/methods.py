"""The methods of the paper's studies, by the names the paper gives them."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Method:
    """How phi is trained and used by the RL learner, or what the learner is told in its place."""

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
    oracle: bool = False
    """No phi: the networks take, where z joins, a vector the env tells them about the opponent (its true
    parameters, or on Football its previous action), so the method bounds every opponent model from above.
    Only a study can run it: the graph knows no opponent's parameters."""

    def z_dim(self, embedding_dim: int, told_dim: int) -> int:
        """Size of what joins the learner's networks where z does: phi's ``embedding_dim``-d representation,
        an oracle's ``told_dim``-d told vector, or nothing (0)."""
        if self.oracle != (told_dim > 0):
            wanted = "a told vector (told_dim > 0)" if self.oracle else "no told vector"
            raise ValueError(f"method {self.name!r} takes {wanted}, got told_dim {told_dim}")
        return embedding_dim if self.representation else told_dim


METHODS: dict[str, Method] = {m.name: m for m in (
    Method("dqn", "dqn", None),
    Method("dqn+mpr-nors", "dqn", "metric"),
    Method("dqn+mpr-rs", "dqn", "metric", resample=True),
    Method("dpiqn", "dqn", "action", rl_into_phi=True),
    Method("dqn+triplet", "dqn", "triplet"),
    Method("dqn+oracle", "dqn", None, oracle=True),
    Method("ppo", "ppo", None),
    Method("ppo+mpr-nors", "ppo", "metric"),
    Method("ppo+mpr-rs", "ppo", "metric", resample=True),
    Method("ppo+actpred", "ppo", "action"),
    Method("ppo+triplet", "ppo", "triplet"),
    Method("ppo+oracle", "ppo", None, oracle=True),
)}


def get_method(name: str) -> Method:
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; expected one of {', '.join(METHODS)}") from None
