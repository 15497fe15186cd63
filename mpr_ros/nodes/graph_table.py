"""The graph's one table: mpr_graph's options and the nodes it starts, with each node's executable,
supervision and parameters, which both mpr_graph (mpr_ros.nodes.launch) and ``ros2 launch mpr_ros
graph.launch.py`` (launch/graph.launch.py) read, so the two start the same graph from the same arguments.

An option ``--refit-every`` is the launch argument ``refit_every:=``, with the same default and help;
test/test_launch_file.py holds the launch file to this table. Nothing here starts a process.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from mpr_ros.envs import env_names, env_spec
from mpr_ros.envs.parallel import ParallelSetup, register_parallel
from mpr_ros.nodes.graph import COMPOSED, NODES, PETTINGZOO, PUBLISHES

PACKAGE_DIR = Path(__file__).resolve().parents[1]
"""mpr_ros/, whose parent goes first on mpr_graph's children's PYTHONPATH (they import the same mpr_ros)."""
REQUIRED, RESPAWN = "required", "respawn"
MONITOR = "graph_monitor"
"""The listener that prints each episode's readout: a thread of mpr_graph, its own node under ros2 launch."""


@dataclass(frozen=True)
class NodeRow:
    name: str
    executable: str
    """The console script (``ros2 run mpr_ros <executable>``), also its module mpr_ros.nodes.<executable>."""
    supervision: str
    """REQUIRED: its exit stops the graph; RESPAWN: it is started again (mpr_graph: with respawn_params)."""
    respawn_params: tuple[str, ...] = ()
    """What a restarted node is told: go on with the bag / the checkpoints its first run began."""


NODE_TABLE = {row.name: row for row in (
    NodeRow("encoder_node", "encoder_node", REQUIRED),
    NodeRow("agent_node", "agent_node", REQUIRED),
    NodeRow(COMPOSED, COMPOSED, REQUIRED),
    NodeRow("trainer_node", "trainer_node", RESPAWN, ("-p", "resume:=true")),
    NodeRow("recorder", "recorder", RESPAWN, ("-p", "append:=true")),
    NodeRow("simulator_bridge", "simulator_bridge", REQUIRED),
)}
"""Every node the graph can start. The bridge, encoder_node and agent_node are required: the robot cannot act
without any of them, and a restarted encoder would encode the rest of the running episode from a fresh
recurrent state, a representation the agent was never trained on."""
RESPAWN_DELAY_MAX = 30.0


@dataclass(frozen=True)
class Argument:
    name: str
    """The launch argument; mpr_graph's option is --name with '-' for '_'."""
    kind: str
    """str, int, float, bool (a flag of mpr_graph, 'true'/'false' in ros2 launch) or path."""
    default: object
    help: str
    choices: tuple | None = None
    metavar: str | None = None
    group: str | None = None
    in_launch: bool = True
    """False: mpr_graph only (what only its own start order uses)."""

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    def text(self) -> str:
        """The default as ros2 launch writes it."""
        return str(self.default).lower() if self.kind == "bool" else str(self.default)

    def parse(self, text: str):
        """The value of ros2 launch's string ``text``; ValueError naming the argument when it is not one."""
        if self.kind == "bool":
            if text.lower() not in ("true", "false"):
                raise ValueError(f"{self.name}:={text}: expected true or false")
            return text.lower() == "true"
        if self.kind == "path":
            return Path(text) if text else None
        try:
            value = {"int": int, "float": float, "str": str}[self.kind](text)
        except ValueError:
            raise ValueError(f"{self.name}:={text}: expected {'an' if self.kind == 'int' else 'a'} "
                             f"{self.kind}") from None
        choices = choices_of(self)
        if choices is not None and value not in choices:
            raise ValueError(f"{self.name}:={text}: expected one of {', '.join(choices)}")
        return value


ENV_CHOICES = "the registered envs and pettingzoo"
PZ_GROUP = "--env pettingzoo (docs/pettingzoo.md)"

ARGUMENTS = (
    Argument("env", "str", "push",
             "push (DQN, discrete actions), keep (PPO, continuous forces; shipped checkpoint), "
             "football (PPO goalkeeper against pool shooters; needs --checkpoint and the football "
             "extra) or pettingzoo (a PettingZoo ParallelEnv: --factory, --ego, --opponent; needs "
             "--checkpoint or --policy)", choices=ENV_CHOICES),
    Argument("factory", "str", "",
             "import path of the ParallelEnv's factory, such as mpe2.simple_tag_v3:parallel_env",
             group=PZ_GROUP),
    Argument("env_kwargs", "str", "",
             "the factory's keyword arguments: a JSON object or pairs such as "
             "continuous_actions=true,max_cycles=50", group=PZ_GROUP),
    Argument("ego", "str", "",
             "the agent agent_node plays", group=PZ_GROUP),
    Argument("opponent", "str", "",
             "the agent the --opponents play (import paths)", group=PZ_GROUP),
    Argument("others", "str", "",
             "policies of every other agent: agent=pkg.mod:name,... or one pkg.mod:name for all",
             group=PZ_GROUP),
    Argument("obs_labels", "str", "",
             "comma list of the ego's observation labels (default obs_0 ..)", group=PZ_GROUP),
    Argument("name", "str", "",
             "the name the env is registered under (default: the factory's module)", group=PZ_GROUP),
    Argument("episode_length", "int", 0,
             "steps per episode (default: the env's max_cycles)", group=PZ_GROUP),
    Argument("policy", "str", "",
             "agent_node plays this policy (import path of (obs, z) -> action or its factory) "
             "instead of the checkpoint's; without a checkpoint for the env no encoder_node runs"),
    Argument("opponents", "str", "test",
             "'train', 'test' (Push: d = 0.5; Football: shooters 3..9) or a list: Push d such as "
             "0.1,0.3, Football shooter ids such as 3,4 (default test)"),
    Argument("pool", "str", "",
             "football: folder of the shooter pool (default: the shipped "
             "mpr_ros/data/football_pool)", metavar="DIR"),
    Argument("checkpoint", "str", "",
             "checkpoint for encoder_node, agent_node and the trainer's start (default: shipped)"),
    Argument("seed", "int", 0,
             "seed of the env, opponent draw and agent (default 0)"),
    Argument("episodes", "int", 10,
             "episodes before the bridge is done; 0 = forever"),
    Argument("epsilon", "float", 0.0,
             "agent's epsilon (default 0: greedy)"),
    Argument("executor", "str", "events",
             "rclpy executor of every node: events (EventsExecutor, default) or single "
             "(SingleThreadedExecutor)", choices=("events", "single")),
    Argument("compose", "bool", False,
             "run encoder_node and agent_node composed in one process (encoder_agent): the "
             "representation hop stays in the process, so a step wakes two processes, not three"),
    Argument("ns", "str", "/mpr",
             "namespace of every node (default /mpr)"),
    Argument("fleet", "int", 0,
             "N robots (lockstep encoder, agent and bridge each) in <ns>/robot1..N, one trainer "
             "and recorder in <ns> reading them all (default 0: one graph in <ns>)", metavar="N"),
    Argument("params_file", "path", "",
             "ROS parameter file (default: the package's graph.yaml)"),
    Argument("train", "bool", False,
             "also run trainer_node (online training)"),
    Argument("train_output", "str", "mpr_train/phi.safetensors",
             "trainer output; versions are <stem>_<n>.safetensors (default "
             "mpr_train/phi.safetensors)"),
    Argument("refit_every", "int", 20,
             "trainer: episodes between refits (default 20)"),
    Argument("epochs", "int", 20,
             "trainer: epochs per refit (default 20)"),
    Argument("record", "str", "",
             "also run the recorder, writing the graph's topics to the bag directory BAG (which "
             "must not exist yet)", metavar="BAG"),
    Argument("record_topics", "str", "",
             "recorder: comma list of topics (default: all of them)"),
    Argument("record_timeout", "float", 120.0,
             "seconds the recorder (and the monitor) get to match the other nodes' publishers "
             "(default 120)", in_launch=False),
    Argument("min_subscribers", "int", 0,
             "observation subscribers the bridge waits for (default: 2, +1 with --train, +1 with "
             "--record; add your own listeners)"),
    Argument("transition_timeout", "float", 120.0,
             "seconds each of encoder_node and agent_node gets to offer its lifecycle services, then to "
             "answer configure (which loads its checkpoint) and activate (default 120)", in_launch=False),
    Argument("stop_timeout", "float", 10.0,
             "seconds a node gets to stop on SIGINT before SIGTERM/SIGKILL (default 10)"),
    Argument("no_monitor", "bool", False,
             "do not print per-episode readouts"),
    Argument("max_respawns", "int", 5,
             "restarts of a respawn node (recorder, trainer) before its exit stops the graph "
             "(default 5)"),
    Argument("respawn_delay", "float", 1.0,
             f"seconds before the first restart of a respawn node, doubled at each next one "
             f"(at most {RESPAWN_DELAY_MAX:.0f}; default 1)"),
)
"""mpr_graph's options, in its --help order; every one but record_timeout and transition_timeout (what
only mpr_graph's own start order uses) is a launch argument."""


def choices_of(argument: Argument) -> tuple | None:
    return env_names() + (PETTINGZOO,) if argument.choices == ENV_CHOICES else argument.choices


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Every ARGUMENTS entry as mpr_graph's option."""
    groups = {}
    for a in ARGUMENTS:
        target = parser if a.group is None else groups.setdefault(a.group, parser.add_argument_group(a.group))
        if a.kind == "bool":
            target.add_argument(a.flag, action="store_true", help=a.help)
            continue
        kw = {"type": {"int": int, "float": float, "path": Path}[a.kind]} if a.kind != "str" else {}
        if a.kind != "path":
            kw["default"] = a.default
        if a.choices is not None:
            kw["choices"] = choices_of(a)
        if a.metavar is not None:
            kw["metavar"] = a.metavar
        target.add_argument(a.flag, help=a.help, **kw)


def from_launch(values: dict[str, str]) -> argparse.Namespace:
    """ros2 launch's argument strings -> the namespace mpr_graph's parser gives (the others at default)."""
    args = argparse.Namespace()
    for a in ARGUMENTS:
        text = values.get(a.name, a.text())
        setattr(args, a.name, a.parse(text))
    return args


def default_params_file() -> Path:
    """config/graph.yaml of the source tree, else the installed share/mpr_ros/config/graph.yaml."""
    source = PACKAGE_DIR.parent / "config" / "graph.yaml"
    if source.is_file():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory
        installed = Path(get_package_share_directory("mpr_ros")) / "config" / "graph.yaml"
        if installed.is_file():
            return installed
    except Exception:  # not installed with an ament index, or AMENT_PREFIX_PATH unset
        pass
    raise FileNotFoundError(f"no graph.yaml found at {source} or in the mpr_ros share directory; "
                            f"pass --params-file")


def prepare(args: argparse.Namespace) -> tuple[Path, str]:
    """Check mpr_graph's arguments and complete them (``env_name``: a PettingZoo env's registered name);
    (the parameter file, the checkpoint: absolute, or the shipped one for --train, or ''). ValueError
    naming what is wrong (FileNotFoundError: no parameter file given or found, ImportError: an env's extra
    is missing)."""
    args.env_name = args.env
    if args.env == PETTINGZOO:
        try:
            args.env_name = register_parallel(ParallelSetup(
                factory=args.factory, ego=args.ego, opponent=args.opponent,
                env_kwargs=args.env_kwargs or "{}",
                obs_labels=tuple(x.strip() for x in args.obs_labels.split(",") if x.strip()), name=args.name,
                episode_length=args.episode_length)).name
        except ValueError as e:
            raise ValueError(f"--env pettingzoo: {e}") from None
    description = env_spec(args.env_name)
    if args.compose and not runs_encoder(args):
        raise ValueError("--compose needs an encoder, and --policy without --checkpoint runs none")
    description.require_installed()  # Football: gfootball, before a checkpoint is asked for; ImportError
    if description.shipped_checkpoint is None and not args.checkpoint and not args.policy:
        raise ValueError(f"--env {args.env} needs --checkpoint: a {description.learner.upper()} checkpoint "
                         f"of the {args.env} study (checkpoints ship for Push, Keep and Football only)")
    if args.pool and not description.takes_pool:
        raise ValueError(f"--pool is the football shooter pool; env {args.env!r} has no pool")
    if args.pool and not Path(args.pool).is_dir():
        raise ValueError(f"--pool {args.pool} is not a folder")
    if args.episodes < 0 or args.refit_every < 1 or args.epochs < 1 or not args.ns.startswith("/") \
            or args.fleet < 0 or args.max_respawns < 0 or args.respawn_delay < 0 \
            or getattr(args, "transition_timeout", 1.0) <= 0:
        raise ValueError("--episodes >= 0, --refit-every >= 1, --epochs >= 1, --fleet >= 0, --max-respawns "
                         ">= 0, --respawn-delay >= 0, --transition-timeout > 0 and an absolute --ns are "
                         "required")
    params_file = args.params_file or default_params_file()
    if not params_file.is_file():
        raise ValueError(f"parameter file {params_file} does not exist")
    checkpoint = args.checkpoint
    if checkpoint:
        checkpoint = str(Path(checkpoint).absolute())
        if not Path(checkpoint).is_file():
            raise ValueError(f"checkpoint {checkpoint} does not exist")
    elif description.shipped_checkpoint is not None:  # the env's own, as the nodes pick when given none
        checkpoint = str(description.shipped_checkpoint)
    record = Path(args.record)
    if args.record and record.exists() and (not record.is_dir() or any(record.iterdir())):
        raise ValueError(f"--record {args.record} already exists and is not empty; a bag is never written "
                         f"over")
    return params_file, checkpoint


def robots(args) -> tuple[str, ...]:
    """The namespaces of a --fleet's robots, <ns>/robot1..N; () for one graph in <ns>."""
    return tuple(f"{args.ns.rstrip('/')}/robot{i}" for i in range(1, args.fleet + 1))


def plan(args) -> list[tuple[str, str, str, int]]:
    """(process name, node, namespace, robot 1..N or 0) of every node to start, in order: a fleet's robots'
    nodes, then the shared ones, the bridges last (they begin the episodes)."""
    names = [n for n in NODES if (n != "trainer_node" or args.train) and (n != "recorder" or args.record)]
    if args.compose:
        names = [COMPOSED] + [n for n in names if n not in ("encoder_node", "agent_node")]
    if not runs_encoder(args):
        names.remove("encoder_node")
    shared = ("trainer_node", "recorder")
    fleet = robots(args)
    if not fleet:
        return [(name, name, args.ns, 0) for name in names]
    lockstep = [n for n in names if n not in shared and n != "simulator_bridge"]
    return ([(f"{n}_robot{i}", n, ns, i) for i, ns in enumerate(fleet, 1) for n in lockstep]
            + [(n, n, args.ns, 0) for n in names if n in shared]
            + [(f"simulator_bridge_robot{i}", "simulator_bridge", ns, i) for i, ns in enumerate(fleet, 1)])


def recorder_counts(args) -> bool:
    """Whether the recorder subscribes to observation and episode (then the bridge waits for it too)."""
    topics = {t.strip() for t in args.record_topics.split(",") if t.strip()}
    return bool(args.record) and (not topics or {"observation", "episode"} <= topics)


def runs_encoder(args) -> bool:
    """Whether the graph has an encoder: not for an agent_node --policy on an env without a checkpoint."""
    env = getattr(args, "env_name", args.env)
    return not (args.policy and not args.checkpoint and env_spec(env).shipped_checkpoint is None)


def recorder_waits_for(args) -> list[str]:
    """The recorded topics that nodes started before the bridge publish."""
    topics = {t.strip() for t in args.record_topics.split(",") if t.strip()}
    nodes = (["encoder_node"] if runs_encoder(args) else []) + ["agent_node"] + (
        ["trainer_node"] if args.train else [])
    return [t for n in nodes for t in PUBLISHES[n] if not topics or t in topics]


def node_params(args, name: str, checkpoint: str, robot: int = 0, robots: tuple[str, ...] = (),
                managed: bool = False) -> list[str]:
    """The -p arguments of node ``name``; robot i (1..N) of a --fleet of the namespaces ``robots``.
    ``managed``: the caller drives the lifecycle transitions of encoder_node and agent_node (mpr_graph);
    else they configure and activate themselves (autostart, as under ros2 launch)."""
    # encoder_node reads the env from its checkpoint's spec; its env is the check, by the registered name
    # (a PettingZoo env's, not 'pettingzoo')
    p = {"env": getattr(args, "env_name", args.env) if name == "encoder_node" else args.env}
    if name == "trainer_node" and args.env == PETTINGZOO:
        # not registered in the trainer's process: the spec comes from its checkpoint or env_spec
        p["env"] = ""
    if args.env == PETTINGZOO and name in ("simulator_bridge", "agent_node", COMPOSED):
        # quoted: rcl reads a -p value as YAML, and a JSON object would be a mapping, not a string
        kwargs = "'" + args.env_kwargs.replace("'", "''") + "'" if args.env_kwargs else ""
        p.update(factory=args.factory, env_kwargs=kwargs, ego=args.ego, opponent=args.opponent,
                 obs_labels=args.obs_labels, name=args.name, episode_length=args.episode_length)
    p["executor"] = args.executor
    seed = args.seed + max(robot - 1, 0)
    if robots and name in ("trainer_node", "recorder"):
        p["namespaces"] = "[" + ",".join(robots) + "]"
    if name == "simulator_bridge":
        observers = args.min_subscribers or (1 + runs_encoder(args) + args.train + recorder_counts(args))
        # composed, agent_node takes its observations from the encoder in-process (encoder_agent) but still
        # listens to the episode events itself
        p.update(opponents=args.opponents, seed=seed, episodes=args.episodes,
                 min_subscribers=observers - (args.compose and not args.min_subscribers),
                 min_episode_subscribers=observers + (not args.no_monitor))
        if args.env == PETTINGZOO:
            p.update(others=args.others)
        if args.pool:
            p.update(pool=str(Path(args.pool).absolute()))
    elif name == "encoder_node":
        p.update(checkpoint=checkpoint)
    elif name in ("agent_node", COMPOSED):  # composed, each of the two nodes takes the ones it declares
        p.update(checkpoint=checkpoint, seed=seed, epsilon=args.epsilon, policy=args.policy)
    if name in ("encoder_node", "agent_node", COMPOSED):
        # every node shares this machine's disk: checkpoints come as files, from the trainer's directory
        p.update(checkpoint_bytes=False)
        if managed:
            p.update(autostart=False)
        if args.train:
            p.update(checkpoint_dir=str(Path(args.train_output).absolute().parent))
    elif name == "trainer_node":
        p.update(checkpoint=checkpoint, output=str(Path(args.train_output).absolute()),
                 refit_every=args.refit_every, epochs=args.epochs, seed=args.seed)
    elif name == "recorder":
        p.update(output=str(Path(args.record).absolute()), topics=args.record_topics,
                 wait_for=",".join(recorder_waits_for(args)))
    out = []
    for k, v in p.items():
        if v == "":
            continue  # rcl refuses "-p name:="; the params file's default (empty) stands
        text = str(v).lower() if isinstance(v, bool) else str(v)
        out += ["-p", f"{k}:={text}"]
    return out
