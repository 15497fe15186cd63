"""encoder_agent: encoder_node and agent_node composed in one process, on one executor.

ROS 2's composition, for Python nodes: the two nodes keep their names, parameters (the params file's
``encoder_node`` and ``agent_node`` blocks; a ``-p`` override reaches each node that declares it), topics and
diagnostics, but the representation they pass each step stays inside the process's DDS participant, so a
lockstep step wakes two processes instead of three (docs/benchmarks.md). The planner-facing topics
(``representation``, ``nearest_opponent``) are published as before.

    ros2 run mpr_ros encoder_agent --ros-args -r __ns:=/mpr --params-file config/graph.yaml
"""
from __future__ import annotations

from mpr_ros.nodes.agent_node import AgentNode
from mpr_ros.nodes.common import run_nodes
from mpr_ros.nodes.encoder_node import EncoderNode


def main(args=None) -> int:
    return run_nodes((EncoderNode, AgentNode), args)


if __name__ == "__main__":
    raise SystemExit(main())
