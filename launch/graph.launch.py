"""ros2 launch mpr_ros graph.launch.py [episodes:=10 train:=true ...]: the graph mpr_graph starts, as
launch_ros nodes, for a full Jazzy install (where mpr_graph still works too).

Every argument is an mpr_graph option of the same default (``--refit-every 10`` is ``refit_every:=10``, a
flag such as ``--train`` is ``train:=true``), and the nodes, their executables and their parameters are the
ones mpr_graph starts: both read mpr_ros.nodes.graph_table, and test/test_launch_file.py holds the names
below to it. What launch_ros does its own way (docs/graph.md): a respawned node is restarted after a fixed
``respawn_delay`` and with the arguments of its first run, so the recorder starts with ``append:=true`` and
the trainer with ``resume:=true``; and every node starts at once, the bridge waiting for its subscribers
(min_subscribers) rather than for the recorder's "ready" line.

Not run in this repository's tests: launch_ros is not on PyPI, where the package's ROS comes from.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from mpr_ros.nodes import graph_table

ARGUMENTS = (
    "env", "factory", "env_kwargs", "ego", "opponent", "others", "obs_labels", "name", "episode_length",
    "policy", "opponents", "pool", "checkpoint", "seed", "episodes", "epsilon", "executor", "compose",
    "ns", "fleet", "params_file", "train", "train_output", "refit_every", "epochs", "record",
    "record_topics", "min_subscribers", "stop_timeout", "no_monitor", "max_respawns", "respawn_delay",
)
REQUIRED = ("simulator_bridge", "encoder_node", "agent_node", "encoder_agent")
"""Their exit ends the launch (the bridge's when it has played its episodes)."""
RESPAWN = ("recorder", "trainer_node")
"""Started again when they exit, up to max_respawns times."""
MONITOR = "graph_monitor"
"""One per robot unless no_monitor: prints each episode's return and readout."""


def launch_nodes(context):
    args = graph_table.from_launch({name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS})
    params_file, checkpoint = graph_table.prepare(args)
    fleet = graph_table.robots(args)
    env = {"PYTHONUNBUFFERED": "1", "RCUTILS_LOGGING_BUFFERED_STREAM": "1"}
    actions = []
    for label, node, ns, robot in graph_table.plan(args):
        respawn = node in RESPAWN
        ros_arguments = ["--params-file", str(params_file),
                         *graph_table.node_params(args, node, checkpoint, robot, fleet),
                         *(graph_table.NODE_TABLE[node].respawn_params if respawn else ())]
        actions.append(Node(
            package="mpr_ros", executable=graph_table.NODE_TABLE[node].executable, exec_name=label,
            namespace=ns, ros_arguments=ros_arguments, output="screen", additional_env=env,
            sigterm_timeout=str(args.stop_timeout), respawn=respawn, respawn_delay=args.respawn_delay,
            respawn_max_retries=args.max_respawns,
            on_exit=Shutdown(reason=f"{label} exited") if node in REQUIRED else None))
    if not args.no_monitor:
        for ns in fleet or (args.ns,):
            actions.append(Node(package="mpr_ros", executable=MONITOR, namespace=ns, output="screen",
                                additional_env=env))
    return actions


def generate_launch_description():
    table = {a.name: a for a in graph_table.ARGUMENTS}
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=table[name].text(), description=table[name].help)
         for name in ARGUMENTS]
        + [OpaqueFunction(function=launch_nodes)])
