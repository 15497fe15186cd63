"""msg_bridge: the one place that knows ROS message layouts and the bag format.

numpy <-> ROS 2 messages (standard common_interfaces types only): the topic contract of the graph
(``contract``), its QoS profiles (``qos``), rosbag2-layout MCAP bags (``bag``: writer, reader with crash
recovery, episodes for training) and one base error class (``errors``). Nodes call it at their edges; the
core (mpr_ros minus mpr_ros.nodes) never imports it.
"""
from msg_bridge.contract import (EPISODE_END, EPISODE_START, NEAREST_OPPONENT, UNKNOWN,
                                 CheckpointAnnouncement, NearestOpponent, StepData, checkpoint_announcement,
                                 checkpoint_data, counters_status, diagnostics_array, episode_event,
                                 nearest_opponent_status, pack_step, pack_step_cdr,
                                 parse_checkpoint_announcement,
                                 parse_checkpoint_data, parse_counters, parse_episode_event,
                                 parse_nearest_opponent, step_labels, unpack_step, unpack_step_cdr)
from msg_bridge.errors import BagError, BridgeError, ContractError

__all__ = [
    "EPISODE_END", "EPISODE_START", "NEAREST_OPPONENT", "UNKNOWN", "CheckpointAnnouncement",
    "NearestOpponent", "StepData", "checkpoint_announcement", "checkpoint_data", "counters_status",
    "diagnostics_array", "episode_event", "nearest_opponent_status", "pack_step", "pack_step_cdr",
    "parse_checkpoint_announcement", "parse_checkpoint_data", "parse_counters", "parse_episode_event",
    "parse_nearest_opponent", "step_labels", "unpack_step", "unpack_step_cdr",
    "BagError", "BridgeError", "ContractError",
]
