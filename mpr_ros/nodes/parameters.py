"""Which parameters of each node change while it runs, the descriptor every parameter is declared with, and
the review of a set-parameters request (common.declare and CountedNode use these; no node here).

Every parameter is declared with its type (from the default), a description and, for a number, its range;
rclpy refuses a value out of range, at start (``-p``) and from ``ros2 param set``, naming the range. The
parameters a node applies while it runs are LIVE's; every other one is read-only (rclpy answers ``ros2 param
set`` with "Trying to set a read-only parameter"): what it configures (a checkpoint, an env, a seed, a
topic) is read once at start, and a restart with ``-p`` is the way to change it.
"""
from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

LIVE = {
    "agent_node": {"epsilon": "the next action"},
    "encoder_node": {"novelty_threshold": "the next nearest_opponent reading"},
    "simulator_bridge": {"action_timeout": "the running wait for an action",
                         "max_retries": "the next action timeout"},
    "trainer_node": {"refit_every": "the next complete episode", "epochs": "the next refit"},
}
"""Node -> {parameter it applies while running: from when}. Each is applied between two callbacks of the
node's executor (so never in the middle of a step), and the table is docs/graph.md's."""

INT_MAX = 2**31 - 1
SEED_RANGE = (0, INT_MAX)


def is_live(node: str, name: str) -> bool:
    return name in LIVE.get(node, {})


def descriptor(name: str, default, description: str, live: bool = False, value_range: tuple | None = None,
               dynamic_typing: bool = False) -> ParameterDescriptor:
    """The ParameterDescriptor of a parameter: its description, read-only unless ``live``, and its range
    (lo, hi) as a FloatingPointRange (a float default) or IntegerRange (an int default, step 1).

    A number must have a range and nothing else may: TypeError naming the parameter otherwise."""
    number = isinstance(default, (int, float)) and not isinstance(default, bool)
    if number and value_range is None:
        raise TypeError(f"parameter {name}: a number is declared with its range (value_range=(lo, hi))")
    if value_range is not None and not number:
        raise TypeError(f"parameter {name}: only a number has a range, got default {default!r}")
    d = ParameterDescriptor(description=description, dynamic_typing=dynamic_typing, read_only=not live)
    if value_range is not None:
        lo, hi = value_range
        if not lo <= default <= hi:
            raise ValueError(f"parameter {name}: default {default} outside its range [{lo}, {hi}]")
        if isinstance(default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
        else:
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
    return d


def review(node: str, changes: dict, declared: set, check=None) -> str | None:
    """Why a set-parameters request is refused, or None to accept it.

    ``changes``: {name: new value}; ``declared``: the names the node declared and holds (a name not yet
    among them is being declared now, and rclpy's own parameters such as use_sim_time pass through);
    ``check(name, value)``: the node's own reason to refuse a live value (an epsilon for a scripted policy),
    or None. rclpy has already refused read-only and out-of-range values; a declared parameter that is not
    live is refused here too, so a descriptor that forgot read_only still changes nothing silently.
    """
    for name, value in changes.items():
        if name not in declared:
            continue
        if not is_live(node, name):
            live = ", ".join(sorted(LIVE.get(node, {}))) or "none"
            return (f"{name} of {node} is read at start only: restart the node with -p {name}:=... "
                    f"(live parameters: {live})")
        reason = check(name, value) if check is not None else None
        if reason:
            return reason
    return None
