"""The QoS profiles of the graph, named once and chosen per topic kind (see the README topic table)."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

STEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
"""Per-step streams: observation, representation, joint_action, reward, and nearest_opponent (no lockstep
paces its listeners, so a planner or monitor that stalls for a few episodes must still find every reading)."""

EVENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
"""One message per lockstep step or per episode that must not be lost: action, episode. As deep as STEP_QOS:
a reliable keep_last writer overwrites what a stalled reader (a recorder the machine starves for a few
seconds) has not acknowledged yet, and the action comes once per step like a per-step stream (100 was 1.4 s
of a flat-out robot's steps, 1000 is about 14 s). A writer's history grows only as it fills: through a 10 s
stall of 28 such topics the publisher's memory rose 8 MB (bench/recorder_cost.py --stall 10)."""

LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""Latest value wins and late joiners get it: checkpoint announcements and bytes, the env's spec."""

DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
"""Counters at 1 Hz (rclpy's default profile, written out)."""

CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
"""/clock, as rclpy's time source subscribes to it (reliable, keep_last 10)."""

TOPIC_QOS = {
    "observation": STEP_QOS, "representation": STEP_QOS, "joint_action": STEP_QOS, "reward": STEP_QOS,
    "nearest_opponent": STEP_QOS, "action": EVENT_QOS, "episode": EVENT_QOS,
    "checkpoint": LATCHED_QOS, "checkpoint_data": LATCHED_QOS, "env_spec": LATCHED_QOS,
    "/diagnostics": DIAGNOSTICS_QOS, "/clock": CLOCK_QOS,
}
"""Topic name (as nodes create them: msg_bridge.contract.TOPIC_TYPES) -> profile."""


def topic_qos(topic: str) -> QoSProfile:
    """The profile of a topic as a bag names it (resolved: /mpr/observation, /diagnostics); a bag recorded
    before diagnostics moved to /diagnostics has it in the node's namespace (/mpr/diagnostics)."""
    if topic in TOPIC_QOS:
        return TOPIC_QOS[topic]
    base = topic.rsplit("/", 1)[-1]
    return TOPIC_QOS[base] if base in TOPIC_QOS else TOPIC_QOS["/" + base]


def describe(qos: QoSProfile) -> str:
    """'reliable, volatile, keep_last 1000' for logs."""
    return (f"{qos.reliability.name.lower()}, {qos.durability.name.lower()}, "
            f"{qos.history.name.lower()} {qos.depth}")
