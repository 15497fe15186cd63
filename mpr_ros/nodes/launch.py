"""mpr_graph: the whole graph in one command (there is no ros2 launch on PyPI, so the package brings its own).

    mpr_graph --opponents test --episodes 10            # shipped checkpoint, d = 0.5
    mpr_graph --opponents train --train --refit-every 10 --train-output /tmp/m/phi.safetensors
    mpr_graph --opponents train --epsilon 1 --episodes 200 --record /tmp/m/sampling_bag
    mpr_graph --env football --checkpoint CKPT --opponents test --episodes 5    # pool shooters, pi_3..pi_9
    mpr_graph --fleet 2 --opponents train --train --record /tmp/m/fleet_bag   # /mpr/robot1, /mpr/robot2
    mpr_graph --env pettingzoo --factory mpe2.simple_tag_v3:parallel_env --ego agent_0 \
        --opponent adversary_0 --opponents mpr_ros.envs.tag_opponents:Chase,mpr_ros.envs.tag_opponents:Guard \
        --others mpr_ros.envs.tag_opponents:Circle --policy mpr_ros.envs.tag_opponents:FleeEgo
    mpr_graph --help

Starts encoder_node, agent_node (and trainer_node with --train, the recorder with --record BAG), then
simulator_bridge, each as its own process in its own process group:

    python -m mpr_ros.nodes.<name> --ros-args --params-file config/graph.yaml -r __ns:=<ns> -p ...

(with --compose, encoder_node and agent_node share one process: ``mpr_ros.nodes.encoder_agent``),

encoder_node and agent_node are managed (lifecycle) nodes: they start with ``autostart:=false``, and before
the next node starts the launcher drives each through configure (which loads and checks the checkpoint)
and then activate with lifecycle_msgs/srv/ChangeState, checking each state with GetState, as nav2's
lifecycle_manager does (mpr_ros.nodes.lifecycle). A failed transition stops the graph, naming the node and
the reason it logged (exit code 1). The bridge still waits until it counts its subscribers (a node is
subscribed once active, but discovery still takes its time).

With ``--fleet N``, N robots: encoder_node, agent_node and simulator_bridge in each of ``<ns>/robot1`` ..
``<ns>/robotN`` (robot i's bridge and agent seeded ``--seed`` + i - 1, so the robots play different
episodes), their processes named ``<node>_robot<i>``; the trainer and the recorder run once in ``<ns>`` with
``namespaces`` set to the robots'; a monitor follows each robot. Done when every bridge is.

forwards their output line by line with a ``[<node>]`` prefix, and runs a listener (graph_monitor) in this
process that prints each episode's return and the nearest-known-opponent readout (the majority over the
encoder's last 10 readings of the episode).

Supervision (graph_table.NODE_TABLE, by node): a ``required`` node's exit stops the graph; a ``respawn`` node
that exits by itself is started again after a backoff (``--respawn-delay`` s, doubled at each restart up to
RESPAWN_DELAY_MAX), at most ``--max-respawns`` times (then it counts as a crash), each restart printed as
``[launch] respawn <n> of <node>``. A respawned recorder adds the next file to the same bag
(``append:=true``; metadata.yaml lists every file), so the graph keeps playing and only the messages in
flight while no recorder listened are missing; a respawned trainer goes on from its newest checkpoint
(``resume:=true``) and announces it again. The bridge, encoder_node and agent_node are required: the robot
cannot act without any of them, and a restarted encoder would encode the rest of the running episode from a
fresh recurrent state, a representation the agent was never trained on; stopping the graph is the honest
answer (the monitor is a thread of this process: it lives and dies with the launcher).

Stops when the bridge is done (it exits after ``--episodes``), on Ctrl-C / SIGINT / SIGTERM, or when a
required node exits by itself (a crash): every remaining node gets SIGINT (its clean ROS shutdown), then
SIGTERM and SIGKILL to its process group after ``--stop-timeout`` s; each child also gets SIGTERM if this
launcher dies (PR_SET_PDEATHSIG), so no orphan is left. Exit code 0 when the bridge finished (or the user
stopped the graph) and every node stopped cleanly (a respawned node: its last run); 1 when a node crashed,
used up its respawns or had to be killed; 2 for bad arguments.

(``python -m mpr_ros.nodes.launch`` is the same command.) The launcher sits above the nodes: it imports
graph_monitor, and nothing but its entry point imports it; the names it shares with the nodes are in
mpr_ros.nodes.graph, its options and the nodes' parameters in mpr_ros.nodes.graph_table (which
``ros2 launch mpr_ros graph.launch.py`` reads too).
"""
from __future__ import annotations

import argparse
import ctypes
import faulthandler
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from mpr_ros.nodes.graph import CONFIGURE_FAILED, MANAGED, RECORDER_READY
from mpr_ros.nodes.graph_monitor import GraphMonitor
from mpr_ros.nodes.lifecycle import GOAL, LifecycleClient, LifecycleTimeout
from mpr_ros.nodes.graph_table import (NODE_TABLE, PACKAGE_DIR, RESPAWN, RESPAWN_DELAY_MAX, add_arguments,
                                       node_params, plan, prepare, recorder_waits_for, robots, runs_encoder)

CLEAN_EXIT = (0, -signal.SIGINT, 128 + signal.SIGINT)


def _set_pdeathsig() -> None:
    """In the child, before exec: SIGTERM when the launcher dies (Linux), so nothing outlives it."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
    except OSError:
        pass


@dataclass
class Child:
    name: str
    cmd: list[str]
    proc: subprocess.Popen | None = None
    stop_requested: bool = False
    killed: bool = False
    thread: threading.Thread | None = None
    node: str = ""
    respawns: int = 0
    ready_marker: str = ""
    ready: threading.Event = field(default_factory=threading.Event)
    configure_failed: str = ""
    """The reason of the last failed configure the child logged (CONFIGURE_FAILED)."""

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


class Launcher:
    """Starts, watches and stops the node processes of one graph."""

    def __init__(self, out=sys.stdout, stop_timeout: float = 10.0):
        self.out = out
        self.stop_timeout = stop_timeout
        self.children: list[Child] = []
        self._lock = threading.Lock()

    def say(self, text: str) -> None:
        with self._lock:
            self.out.write(text + "\n")
            self.out.flush()

    def start(self, name: str, cmd: list[str], env: dict, node: str = "") -> Child:
        child = Child(name, cmd, node=node or name)
        self._spawn(child, env)
        self.children.append(child)
        self.say(f"[launch] started {name} (pid {child.pid})")
        return child

    def _spawn(self, child: Child, env: dict) -> None:
        child.proc = subprocess.Popen(child.cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, env=env, start_new_session=True,
                                      preexec_fn=_set_pdeathsig, text=True, bufsize=1, errors="replace")
        child.thread = threading.Thread(target=self._forward, args=(child,), daemon=True,
                                        name=f"log-{child.name}")
        child.thread.start()

    def respawn(self, child: Child, env: dict) -> None:
        """Start a respawn node again in its place, told to go on (its NODE_TABLE respawn_params)."""
        child.thread.join(timeout=2.0)
        child.respawns += 1
        if child.respawns == 1:
            child.cmd = child.cmd + list(NODE_TABLE[child.node].respawn_params)
        self._spawn(child, env)
        self.say(f"[launch] respawn {child.respawns} of {child.name} (pid {child.pid})")

    def _forward(self, child: Child) -> None:
        for line in child.proc.stdout:
            self.say(f"[{child.name}] {line.rstrip()}")
            if child.ready_marker and child.ready_marker in line:
                child.ready.set()
            if CONFIGURE_FAILED in line:
                child.configure_failed = line.split(CONFIGURE_FAILED, 1)[1].strip()

    def wait_ready(self, child: Child, timeout: float, stop: threading.Event) -> bool:
        """Until the child logs its ready_marker; False when it dies, time runs out or stop is set."""
        deadline = time.monotonic() + timeout
        while not child.ready.wait(0.1):
            if not child.alive() or stop.is_set() or time.monotonic() > deadline:
                return False
        return True

    def _signal(self, child: Child, sig: int) -> None:
        try:
            os.killpg(child.pid, sig)  # the child's own process group (start_new_session)
        except ProcessLookupError:
            pass

    def stop_all(self, last: tuple[str, ...] = ()) -> None:
        """SIGINT to every running node, then SIGTERM, then SIGKILL after the timeouts; reap all.

        Nodes named in ``last`` are stopped after the others (the recorder, so it takes what they sent).
        """
        first = [c for c in self.children if c.name not in last]
        self._stop_group(first)
        self._stop_group([c for c in self.children if c.name in last])
        for c in self.children:
            c.proc.wait()
            # also whatever the node itself started in its group
            self._signal(c, signal.SIGKILL)
            if c.thread is not None:
                c.thread.join(timeout=2.0)

    def _stop_group(self, children: list[Child]) -> None:
        running = [c for c in children if c.alive()]
        for c in running:
            c.stop_requested = True
            self._signal(c, signal.SIGINT)
        for sig, timeout in ((signal.SIGTERM, self.stop_timeout), (signal.SIGKILL, 3.0)):
            deadline = time.monotonic() + timeout
            while any(c.alive() for c in running) and time.monotonic() < deadline:
                time.sleep(0.05)
            for c in running:
                if c.alive():
                    self.say(f"[launch] {c.name} did not stop within {timeout:.0f} s: "
                             f"{signal.Signals(sig).name}")
                    c.killed = True
                    self._signal(c, sig)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mpr_graph", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        params_file, checkpoint = prepare(args)
    except ImportError as e:  # an env's extra is missing: one line naming the install command, not the usage
        raise SystemExit(f"mpr_graph: error: {e}")
    except (ValueError, FileNotFoundError) as e:
        parser.error(str(e))
    # a crash in rclpy's C code (this process runs several contexts and threads) shows each thread's stack
    faulthandler.enable()
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_LOGGING_BUFFERED_STREAM"] = "1"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    # the children import the same mpr_ros as this launcher
    paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    env["PYTHONPATH"] = os.pathsep.join([str(PACKAGE_DIR.parent)] + paths)

    launcher = Launcher(stop_timeout=args.stop_timeout)
    stop = threading.Event()
    reason = {"why": None}

    def on_signal(signum, _frame):
        reason["why"] = reason["why"] or f"stopped by {signal.Signals(signum).name}"
        stop.set()
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    fleet = robots(args)
    monitors = [] if args.no_monitor else [_Monitor(ns, launcher, f"monitor {ns}" if fleet else "monitor")
                                           for ns in fleet or (args.ns,)]
    code = 0
    lifecycle = _Lifecycle(args.ns)
    starting = []  # (child, fully qualified node name) of the managed nodes started and not yet active
    try:
        for label, name, ns, robot in plan(args):
            if starting and name not in MANAGED:
                why = lifecycle.bring_up(starting, args.transition_timeout, stop)
                starting = []
                if stop.is_set():
                    break
                if why:
                    reason["why"] = reason["why"] or why
                    code = 1
                    break
            if name == "simulator_bridge" and robot <= 1 and runs_encoder(args):
                for monitor in monitors:
                    if not monitor.wait_matched(args.record_timeout, stop):
                        # a short episode is over before a late match: its readouts would be lost, not late
                        launcher.say(f"[launch] the monitor did not match encoder_node's nearest_opponent "
                                     f"within {args.record_timeout:.0f} s; readouts may be missing")
            cmd = [sys.executable, "-m", f"mpr_ros.nodes.{name}", "--ros-args",
                   "--params-file", str(params_file), "-r", f"__ns:={ns}",
                   *node_params(args, name, checkpoint, robot, fleet, managed=True)]
            child = launcher.start(label, cmd, env, node=name)
            starting += [(child, f"{ns.rstrip('/')}/{node}") for node in MANAGED.get(name, ())]
            if name == "recorder":
                # discovery between the recorder and each node takes its own time (under load, seconds):
                # the bridge, which starts the episodes, waits until the recorder sees every publisher
                child.ready_marker = RECORDER_READY
                if not launcher.wait_ready(child, args.record_timeout, stop):
                    reason["why"] = reason["why"] or (
                        f"the recorder did not match the publishers of {recorder_waits_for(args)} within "
                        f"{args.record_timeout:.0f} s")
                    code = 1
                    break
        bridges = [c for c in launcher.children if c.name.startswith("simulator_bridge")]
        due: dict[str, float] = {}  # the respawn nodes that exited, and when each starts again
        while not stop.is_set() and code == 0:
            failed = [b for b in bridges if not b.alive() and b.proc.returncode != 0]
            if failed:
                reason["why"] = f"{failed[0].name} exited with code {failed[0].proc.returncode}"
                code = 1
                break
            if bridges and not any(b.alive() for b in bridges):
                reason["why"] = "bridge done"
                break
            now = time.monotonic()
            for c in launcher.children:
                if c.name in due and now >= due[c.name]:
                    del due[c.name]
                    launcher.respawn(c, env)
            crashed = [c for c in launcher.children
                       if c not in bridges and c.name not in due and not c.alive()]
            given_up = [c for c in crashed
                        if NODE_TABLE[c.node].supervision != RESPAWN or c.respawns >= args.max_respawns]
            if given_up:
                c = given_up[0]
                spent = f" after {c.respawns} respawns" if NODE_TABLE[c.node].supervision == RESPAWN else ""
                reason["why"] = (f"{c.name} ({NODE_TABLE[c.node].supervision}) exited by itself with code "
                                 f"{c.proc.returncode}{spent}")
                code = 1
                break
            for c in crashed:
                delay = min(args.respawn_delay * 2 ** c.respawns, RESPAWN_DELAY_MAX)
                launcher.say(f"[launch] {c.name} (respawn) exited with code {c.proc.returncode}: restarting "
                             f"in {delay:g} s ({c.respawns + 1} of {args.max_respawns})")
                due[c.name] = now + delay
            stop.wait(0.1)
        if reason["why"] == "bridge done":
            for monitor in monitors:
                monitor.drain(timeout=3.0)  # the last episode's final readings
    finally:
        running = sum(c.alive() for c in launcher.children)
        launcher.say(f"[launch] {reason['why'] or 'stopping'}: stopping {running} running node(s)")
        launcher.stop_all(last=("recorder",))
        lifecycle.close()
        for monitor in monitors:
            monitor.close()
    for c in launcher.children:
        rc = c.proc.returncode
        clean = rc == 0 or (c.stop_requested and rc in CLEAN_EXIT)
        if c.killed or not clean:
            code = 1
        respawned = f" (respawned {c.respawns} times)" if c.respawns else ""
        launcher.say(f"[launch] {c.name}: exit code {rc}{' (killed)' if c.killed else ''}{respawned}")
    s = [x for monitor in monitors if monitor.node is not None for x in monitor.node.summaries]
    if s:
        mean = sum(x.ret for x in s) / len(s)
        launcher.say(f"[launch] {len(s)} episodes, mean return {mean:.3f}")
    return code


class _Lifecycle:
    """The launcher's lifecycle manager: a client node on its own context (no signal handlers), spun in this
    thread only while it waits for an answer."""

    def __init__(self, ns: str):
        self.context = rclpy.Context()
        rclpy.init(args=["--ros-args", "-r", f"__ns:={ns}"], context=self.context,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("mpr_graph_lifecycle", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def bring_up(self, targets: list[tuple[Child, str]], timeout: float, stop: threading.Event) -> str | None:
        """Configure every target, then activate every one, each state checked with GetState; None when all
        are active (or ``stop`` is set), else why not (the node, the transition and the reason the node
        logged)."""
        clients = [(child, LifecycleClient(self.node, self.executor, fqn, child.alive))
                   for child, fqn in targets]
        for child, client in clients:
            deadline = time.monotonic() + timeout
            while not client.wait_for_services(0.2):
                if stop.is_set():
                    return None
                if not child.alive():
                    return (f"{child.name} exited with code {child.proc.returncode} before {client.target} "
                            f"offered its lifecycle services")
                if time.monotonic() > deadline:
                    return f"{client.target} offered no lifecycle services within {timeout:g} s"
        for transition in ("configure", "activate"):
            for child, client in clients:
                if stop.is_set():
                    return None
                try:
                    if not client.change(transition, timeout):
                        return f"{client.target} ({child.name}): {transition} failed: " + (
                            self.logged_reason(child) if transition == "configure" else "see its log")
                    state = client.state(timeout)
                except LifecycleTimeout as err:
                    return f"{err} ({transition})"
                if state != GOAL[transition]:
                    return (f"{client.target} ({child.name}) is {state} after {transition}, expected "
                            f"{GOAL[transition]}")
        return None

    @staticmethod
    def logged_reason(child: Child) -> str:
        """What the node logged with its failed configure (the line reaches this process just after the
        answer: waited for up to 2 s)."""
        deadline = time.monotonic() + 2.0
        while not child.configure_failed and time.monotonic() < deadline:
            time.sleep(0.05)
        return child.configure_failed or "no reason logged"

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


class _Monitor:
    """graph_monitor spinning in a thread of this process, on its own context (no signal handlers)."""

    def __init__(self, ns: str, launcher: Launcher, label: str):
        self.context = rclpy.Context()
        rclpy.init(args=["--ros-args", "-r", f"__ns:={ns}"], context=self.context,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = GraphMonitor(printer=lambda line: launcher.say(f"[{label}] {line}"), context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._running = True
        self.thread = threading.Thread(target=self._spin, daemon=True, name="monitor")
        self.thread.start()

    def _spin(self) -> None:
        while self._running and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except Exception:  # context shut down under us
                break

    def wait_matched(self, timeout: float, stop: threading.Event) -> bool:
        """Until the encoder's nearest_opponent publisher matches; False when time runs out or stop is set."""
        deadline = time.monotonic() + timeout
        while self.node.nearest_sub.get_publisher_count() < 1:
            if stop.wait(0.05) or time.monotonic() > deadline:
                return False
        return True

    def drain(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while self.node.pending() and time.monotonic() < deadline:
            time.sleep(0.05)

    def close(self) -> None:
        self._running = False
        self.thread.join(timeout=2.0)
        self.node.flush(force=True)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


if __name__ == "__main__":
    sys.exit(main())
