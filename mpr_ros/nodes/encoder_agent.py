"""encoder_agent: encoder_node and agent_node composed in one process, on one executor.

ROS 2's composition, for Python nodes: the two nodes keep their names, parameters (the params file's
``encoder_node`` and ``agent_node`` blocks; a ``-p`` override reaches each node that declares it), topics and
diagnostics, and a lockstep step wakes two processes instead of three (docs/benchmarks.md). The step's
messages go from one to the other in-process, as rclcpp's intra-process communication would take them: the
encoder hands each observation it takes to agent_node, and each representation the moment it publishes it
(planners and recorders get it as before), so agent_node acts within the encoder's callback instead of
waiting for the executor to deliver DDS copies; it does not subscribe to those two topics at all
(``observations_in_process`` and ``representations_in_process`` in its diagnostics count what it was
handed). An encoder with ``namespaces`` serves several robots and hands nothing over: agent_node then
subscribes to its topics as it always does.

    ros2 run mpr_ros encoder_agent --ros-args -r __ns:=/mpr --params-file config/graph.yaml
"""
from __future__ import annotations

from mpr_ros.nodes.agent_node import AgentNode
from mpr_ros.nodes.common import run_nodes
from mpr_ros.nodes.encoder_node import EncoderNode


def link(encoder: EncoderNode, agent: AgentNode) -> None:
    topics = encoder.served_topics()
    if topics:
        agent.take_in_process(topics)
        encoder.hand_over = agent.hand_over


def main(args=None) -> int:
    return run_nodes((EncoderNode, AgentNode), args, link=link)


if __name__ == "__main__":
    raise SystemExit(main())
