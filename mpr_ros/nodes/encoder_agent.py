"""encoder_agent: encoder_node and agent_node composed in one process, on one executor.

ROS 2's composition, for Python nodes: the two nodes keep their names, parameters (the params file's
``encoder_node`` and ``agent_node`` blocks; a ``-p`` override reaches each node that declares it), topics and
diagnostics, and a lockstep step wakes two processes instead of three (docs/benchmarks.md). The
representation goes from one to the other in-process, as rclcpp's intra-process communication would take it:
the encoder publishes it (planners and recorders get it as before) and hands the same bytes to agent_node at
once, which acts on them without waiting for the executor to deliver the DDS copy, and skips that copy
(``representations_in_process`` in its diagnostics). A representation of another topic than agent_node's (an
encoder with ``namespaces``) is not handed over, and agent_node reads its own topic as it always does.

    ros2 run mpr_ros encoder_agent --ros-args -r __ns:=/mpr --params-file config/graph.yaml
"""
from __future__ import annotations

from mpr_ros.nodes.agent_node import AgentNode
from mpr_ros.nodes.common import run_nodes
from mpr_ros.nodes.encoder_node import EncoderNode


def link(encoder: EncoderNode, agent: AgentNode) -> None:
    encoder.hand_over = agent.hand_over


def main(args=None) -> int:
    return run_nodes((EncoderNode, AgentNode), args, link=link)


if __name__ == "__main__":
    raise SystemExit(main())
