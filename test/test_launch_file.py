"""launch/graph.launch.py against the table mpr_graph reads (mpr_ros.nodes.graph_table), without launch_ros.

launch_ros is not on PyPI, so ``ros2 launch`` cannot run here. The file's names are held to the table by
its source (ast), and its code runs against stand-ins of the few launch and launch_ros classes it uses,
which only record what they are given: the nodes it would start, with which arguments.
"""
import ast
import importlib.util
import sys
import types

import pytest

from mpr_ros.nodes import graph_table
from mpr_ros.nodes.launch import build_parser
from conftest import REPO

LAUNCH_FILE = REPO / "launch" / "graph.launch.py"


def literal(name):
    """The value of the launch file's module-level assignment ``name``."""
    tree = ast.parse(LAUNCH_FILE.read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and [t.id for t in node.targets] == [name]:
            return ast.literal_eval(node.value)
    raise AssertionError(f"{LAUNCH_FILE} assigns no {name}")


def test_the_launch_file_names_every_argument_and_node_of_the_table_and_nothing_else():
    arguments = literal("ARGUMENTS")
    assert len(arguments) == len(set(arguments))
    assert set(arguments) == {a.name for a in graph_table.ARGUMENTS if a.in_launch}
    supervision = {n: row.supervision for n, row in graph_table.NODE_TABLE.items()}
    assert set(literal("REQUIRED")) == {n for n, s in supervision.items() if s == graph_table.REQUIRED}
    assert set(literal("RESPAWN")) == {n for n, s in supervision.items() if s == graph_table.RESPAWN}
    assert literal("MONITOR") == graph_table.MONITOR
    # every Node is the package's, and no argument is declared but through the table
    tree = ast.parse(LAUNCH_FILE.read_text(encoding="utf-8"))
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)]
    nodes = [c for c in calls if c.func.id == "Node"]
    assert nodes and all({k.arg: ast.literal_eval(k.value) for k in c.keywords if k.arg == "package"}
                         == {"package": "mpr_ros"} for c in nodes)
    declared = [c for c in calls if c.func.id == "DeclareLaunchArgument"]
    assert len(declared) == 1 and isinstance(declared[0].args[0], ast.Name)  # the loop over ARGUMENTS


class Recorded:
    """Stands in for a launch class: keeps its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


@pytest.fixture
def launch_file(monkeypatch):
    """The launch file, imported with stand-ins for launch and launch_ros."""
    class LaunchConfiguration(Recorded):
        def perform(self, context):
            return context.get(self.args[0], context["__defaults__"][self.args[0]])

    mods = {name: types.ModuleType(name) for name in ("launch", "launch.actions", "launch.substitutions",
                                                      "launch_ros", "launch_ros.actions")}
    mods["launch"].LaunchDescription = Recorded
    for cls in ("DeclareLaunchArgument", "OpaqueFunction", "Shutdown"):
        setattr(mods["launch.actions"], cls, type(cls, (Recorded,), {}))
    mods["launch.substitutions"].LaunchConfiguration = LaunchConfiguration
    mods["launch_ros.actions"].Node = type("Node", (Recorded,), {})
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location("graph_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run(launch_file, **values):
    """The launch description's arguments {name: (default, description)} and the nodes it starts with
    ``values``: {process name: (executable, namespace, ros_arguments, the Node's other arguments)}."""
    description = launch_file.generate_launch_description()
    *declared, opaque = description.args[0]
    arguments = {d.args[0]: (d.kwargs["default_value"], d.kwargs["description"]) for d in declared}
    context = {**values, "__defaults__": {k: v[0] for k, v in arguments.items()}}
    nodes = opaque.kwargs["function"](context)
    return arguments, {n.kwargs.get("exec_name", n.kwargs["executable"] + n.kwargs["namespace"]):
                       (n.kwargs["executable"], n.kwargs["namespace"], n.kwargs.get("ros_arguments", []),
                        n.kwargs) for n in nodes}


def params(ros_arguments):
    return dict(x.split(":=", 1) for x in ros_arguments[3::2]) if ros_arguments else {}


def test_its_arguments_are_mpr_graphs_options_with_their_defaults_and_help(launch_file):
    arguments, _ = run(launch_file)
    options = {a.dest: a for a in build_parser()._actions if a.dest != "help"}
    assert set(arguments) == set(options) - {"record_timeout", "transition_timeout"}
    for name, (default, description) in arguments.items():
        assert description == options[name].help
        assert default == ("" if options[name].default is None else str(options[name].default).lower()
                           if isinstance(options[name].default, bool) else str(options[name].default))


def test_the_same_values_give_the_namespace_mpr_graph_parses():
    argv = ["--train", "--refit-every", "7", "--epsilon", "0.25", "--fleet", "2", "--env", "push"]
    launch = {"train": "true", "refit_every": "7", "epsilon": "0.25", "fleet": "2", "env": "push"}
    assert vars(graph_table.from_launch(launch)) == vars(build_parser().parse_args(argv))
    with pytest.raises(ValueError, match="refit_every:=often: expected an int"):
        graph_table.from_launch({"refit_every": "often"})
    with pytest.raises(ValueError, match="train:=yes: expected true or false"):
        graph_table.from_launch({"train": "yes"})
    with pytest.raises(ValueError, match="executor:=fast: expected one of events, single"):
        graph_table.from_launch({"executor": "fast"})


def test_by_default_it_starts_mpr_graphs_three_nodes_and_a_monitor_the_bridge_ending_it(launch_file):
    _, nodes = run(launch_file, episodes="3")
    assert set(nodes) == {"encoder_node", "agent_node", "simulator_bridge", "graph_monitor/mpr"}
    for label in ("encoder_node", "agent_node", "simulator_bridge"):
        executable, ns, ros_arguments, kw = nodes[label]
        assert executable == label and ns == "/mpr" and not kw["respawn"]
        assert ros_arguments[:2] == ["--params-file", str(REPO / "config" / "graph.yaml")]
        assert type(kw["on_exit"]).__name__ == "Shutdown"
    bridge = params(nodes["simulator_bridge"][2])
    assert bridge["episodes"] == "3" and bridge["min_subscribers"] == "2"
    assert bridge["min_episode_subscribers"] == "3"  # the monitor listens to episode too
    assert params(nodes["encoder_node"][2])["checkpoint_bytes"] == "false"


def test_a_fleet_with_trainer_and_recorder_as_mpr_graph_starts_it(launch_file, tmp_path):
    bag = tmp_path / "bag"
    _, nodes = run(launch_file, fleet="2", train="true", record=str(bag), no_monitor="true",
                   train_output=str(tmp_path / "phi.safetensors"))
    assert set(nodes) == {"encoder_node_robot1", "agent_node_robot1", "encoder_node_robot2",
                          "agent_node_robot2", "trainer_node", "recorder", "simulator_bridge_robot1",
                          "simulator_bridge_robot2"}
    assert nodes["agent_node_robot2"][1] == "/mpr/robot2" and nodes["trainer_node"][1] == "/mpr"
    assert params(nodes["agent_node_robot2"][2])["seed"] == "1"  # robot i: seed + i - 1
    for label, again in (("trainer_node", "resume"), ("recorder", "append")):
        _, _, ros_arguments, kw = nodes[label]
        assert kw["respawn"] and kw["respawn_max_retries"] == 5 and kw["on_exit"] is None
        p = params(ros_arguments)
        assert p["namespaces"] == "[/mpr/robot1,/mpr/robot2]" and p[again] == "true"
    assert params(nodes["recorder"][2])["output"] == str(bag)
    assert params(nodes["simulator_bridge_robot1"][2])["min_subscribers"] == "4"  # + trainer, recorder


def test_bad_arguments_are_refused_as_mpr_graph_refuses_them(launch_file, tmp_path):
    with pytest.raises(ValueError, match="--episodes >= 0"):
        run(launch_file, episodes="-1")
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "x").write_text("")
    with pytest.raises(ValueError, match="already exists and is not empty"):
        run(launch_file, record=str(tmp_path / "bag"))


def test_the_package_share_directory_holds_the_launch_file():
    """Where `ros2 launch mpr_ros graph.launch.py` looks: colcon installs it, scripts/venv.sh links it."""
    from pathlib import Path

    from ament_index_python.packages import get_package_share_directory

    installed = Path(get_package_share_directory("mpr_ros")) / "launch" / "graph.launch.py"
    assert installed.read_text(encoding="utf-8") == LAUNCH_FILE.read_text(encoding="utf-8")
