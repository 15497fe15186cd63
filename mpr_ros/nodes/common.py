"""What every node of the graph shares: typed, described parameters with ranges (read-only but for the few
each node applies live: mpr_ros.nodes.parameters), counted rejections, 1 Hz diagnostics on /diagnostics with
levels, QoS overrides on the inputs a robot feeds, the lifecycle of the managed nodes, and a main loop that
shuts down cleanly."""
from __future__ import annotations

import collections
import copy
import faulthandler
import os
import signal
import socket
import time
import traceback
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import String, UInt8MultiArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNodeMixin, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription

from msg_bridge.contract import (EPISODE_END, EPISODE_START, CheckpointAnnouncement, counters_status,
                                 counters_level, diagnostics_array, parse_checkpoint_announcement,
                                 parse_checkpoint_data, parse_episode_event)
from msg_bridge.errors import ContractError
from mpr_ros.checkpoint import (CheckpointError, UntrustedCheckpoint, check_path_form, file_sha256,
                                trusted_path)
from mpr_ros.envs.parallel import ParallelSetup
from mpr_ros.nodes.graph import CONFIGURE_FAILED, PETTINGZOO
from mpr_ros.nodes.parameters import INT_MAX, descriptor, is_live, review
from mpr_ros.nodes.trace import Trace
from msg_bridge.qos import DIAGNOSTICS_QOS, LATCHED_QOS

EXECUTORS = {"events": EventsExecutor, "single": SingleThreadedExecutor}


class StartupError(Exception):
    """A node cannot start with its parameters (an unknown opponent, a damaged file, a missing extra). The
    node has logged why, with what was expected; ``run`` exits with code 1 without a traceback."""


class ConfigureError(Exception):
    """What keeps a managed node from configuring (its env, its policy), in words: the configure
    transition fails with it and the node stays unconfigured."""


def declare(node: Node, name: str, default, description: str, dynamic_typing: bool = False,
            value_range: tuple | None = None):
    """Declare a parameter with a typed default, a description and, for a number, its range (lo, hi);
    read-only unless mpr_ros.nodes.parameters.LIVE lists it for the node. Return its value.

    ``dynamic_typing`` lets a string parameter also take a number from ``-p name:=0.5``.
    """
    kind = getattr(node, "kind", node.get_name())
    value = node.declare_parameter(name, default, descriptor(name, default, description, is_live(kind, name),
                                                             value_range, dynamic_typing)).value
    if hasattr(node, "declared"):
        node.declared.add(name)
    return value


ROBOT_INPUT_QOS = QoSOverridingOptions.with_default_policies()
"""On a subscription a robot feeds: its reliability, history and depth can be overridden at start,
``-p qos_overrides./mpr/observation.subscription.reliability:=best_effort`` (a robot's best-effort sensor
stream); the contract's profile (msg_bridge.qos) stays the default."""


def declare_parallel_setup(node: Node, env: str) -> ParallelSetup | None:
    """Declare the PettingZoo env's parameters (factory, env_kwargs, ego, opponent, obs_labels, name,
    episode_length); their setup when ``env`` is 'pettingzoo', else None."""
    factory = declare(node, "factory", "", "env pettingzoo: import path of the ParallelEnv's factory, "
                                           "such as mpe2.simple_tag_v3:parallel_env.")
    kwargs = declare(node, "env_kwargs", "{}", "env pettingzoo: the factory's keyword arguments, a JSON "
                                               "object such as {\"continuous_actions\": true}.")
    ego = declare(node, "ego", "", "env pettingzoo: the agent agent_node plays (e.g. agent_0).")
    opponent = declare(node, "opponent", "", "env pettingzoo: the agent the opponents play (e.g. "
                                             "adversary_0).")
    labels = declare(node, "obs_labels", "", "env pettingzoo: comma list of the ego's observation labels; "
                                             "empty = obs_0 .. obs_{n-1}.")
    name = declare(node, "name", "", "env pettingzoo: the name it is registered under; empty = the "
                                     "factory's module (simple_tag_v3).")
    length = declare(node, "episode_length", 0, "env pettingzoo: steps per episode; 0 = the env's own "
                                                "(max_cycles, max_steps or max_episode_steps).",
                     value_range=(0, INT_MAX))
    if env != PETTINGZOO:
        return None
    return ParallelSetup(factory=factory, ego=ego, opponent=opponent, env_kwargs=kwargs,
                         obs_labels=tuple(x.strip() for x in labels.split(",") if x.strip()), name=name,
                         episode_length=length)


def declare_namespaces(node: Node, what: str) -> list[str]:
    """The ``namespaces`` parameter: a string array (``namespaces:=[/robot1,/robot2]``) or a comma list, as
    absolute namespaces; [] (the default) for the node's own namespace, with relative topic names as
    before, so remapping still applies."""
    value = declare(node, "namespaces", "", f"Namespaces whose contract topics {what}, as a string array "
                                            f"or a comma list (/robot1,/robot2); empty = the node's own.",
                    dynamic_typing=True)
    items = value.split(",") if isinstance(value, str) else list(value)
    out = []
    for item in (str(x).strip() for x in items):
        if not item:
            continue
        if not item.startswith("/"):
            raise ValueError(f"namespaces must be absolute (/robot1), got {item!r}")
        ns = "/" + item.strip("/")
        if ns not in out:
            out.append(ns)
    return out


def topic_in(namespace: str, name: str) -> str:
    """The absolute name of topic ``name`` in ``namespace`` (/robot1, observation: /robot1/observation)."""
    return "/" + "/".join(p for p in (namespace.strip("/"), name.strip("/")) if p)


WARN_WINDOW = 10
"""Diagnostics statuses (1 Hz) over which a rising drop or timeout counter keeps the level at WARN."""


class CountedNode(Node):
    """A Node with named counters, published on ``/diagnostics`` once per second, and live parameters.

    ``reject(reason, text)`` logs what was expected, counts ``rejected_<reason>`` and ``rejected``; the
    caller drops the message and goes on.

    Diagnostics: one status named by the node's fully qualified name (so every robot's nodes share
    /diagnostics, where diagnostic_aggregator and rqt_robot_monitor listen, and a listener tells them apart
    by name), ``hardware_id`` the parameter's, its level from msg_bridge.contract.counters_level: ERROR with
    ``fault()``, WARN while a drop or timeout counter rose within the last WARN_WINDOW statuses.

    Parameters: a ``ros2 param set`` of a live one (parameters.LIVE) is reviewed (``check_parameter``) and
    then applied (``apply_parameter``, between two callbacks); any other is refused with a reason.
    """

    def __init__(self, name: str, executor: str = "events", **kwargs):
        super().__init__(name, **kwargs)
        self.kind = name
        """The node's name as the code names it (remapping aside): parameters.LIVE's key."""
        self.declared: set[str] = set()
        self.add_on_set_parameters_callback(self._review_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.counters: collections.Counter = collections.Counter(rejected=0)
        self.done = False
        self.exit_code = 0
        self.executor_kind = declare(
            self, "executor", executor,
            "rclpy executor that spins this node: 'events' (rclpy.experimental.EventsExecutor, whose wait "
            "and dispatch run in C++, so the lockstep's hops cost less) or 'single' "
            "(SingleThreadedExecutor).")
        if self.executor_kind not in EXECUTORS:
            raise ValueError(f"executor must be one of {sorted(EXECUTORS)}, got {self.executor_kind!r}")
        self.hardware_id = declare(self, "hardware_id", "", "hardware_id of this node's diagnostics status; "
                                                            "empty = <host name>:<node namespace>.") or (
            f"{socket.gethostname()}:{self.get_namespace()}")
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self._diag_before: collections.deque = collections.deque(maxlen=WARN_WINDOW)
        self._diag_timer = self.create_timer(1.0, self.publish_diagnostics)
        self.trace = Trace(name)
        """The lockstep's hand-off times (mpr_ros.nodes.trace; off unless MPR_TRACE is set)."""

    def destroy_node(self) -> None:
        self.trace.write()
        super().destroy_node()

    # --- live parameters ---------------------------------------------------------------------
    def check_parameter(self, name: str, value) -> str | None:
        """Why a live parameter may not take ``value`` now (already in its range), or None."""
        return None

    def apply_parameter(self, name: str, value) -> None:
        """Start using a live parameter's new value: by default the attribute of its name."""
        setattr(self, name, value)

    def _review_parameters(self, params) -> SetParametersResult:
        reason = review(self.kind, {p.name: p.value for p in params}, self.declared, self.check_parameter)
        if reason:
            self.get_logger().warning(f"parameter change refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params) -> None:
        for p in params:
            if p.name in self.declared:  # not the declaration itself
                self.apply_parameter(p.name, p.value)
                self.get_logger().info(f"parameter {p.name} set to {p.value!r}")

    def subscribe_robot_input(self, msg_type, topic: str, callback, qos, with_info: bool = False, **kwargs):
        """A subscription a robot feeds, with its QoS overridable at start (ROBOT_INPUT_QOS); ``with_info``:
        ``callback(message, info)`` (subscribe_with_info)."""
        subscribe = self.subscribe_with_info if with_info else self.create_subscription
        # a copy: rclpy writes the overrides into the profile it is given, the contract's shared constant
        return subscribe(msg_type, topic, callback, copy.copy(qos), qos_overriding_options=ROBOT_INPUT_QOS,
                         **kwargs)

    def subscribe_with_info(self, msg_type, topic: str, callback, qos, **kwargs):
        """A subscription whose ``callback(message, info)`` gets the middleware's message info (reception and
        source times) on either executor."""
        if self.executor_kind == "single":
            return self.create_subscription(msg_type, topic, callback, qos, **kwargs)
        # rclpy's EventsExecutor (7.1) calls a callback that takes message info with the one tuple
        # take_message returns, (message, info), so a two-argument callback fails ("SystemError: null
        # argument to internal routine"): a one-argument callback, marked as one that takes info, gets it
        sub = self.create_subscription(msg_type, topic, lambda taken: callback(*taken), qos, **kwargs)
        if not isinstance(getattr(sub, "_callback_type", None), Subscription.CallbackType):
            raise ValueError("message info on the EventsExecutor needs rclpy's Subscription._callback_type "
                             "(rclpy 7.1); run with executor:=single")
        sub._callback_type = Subscription.CallbackType.WithMessageInfo
        return sub

    def reject(self, reason: str, text: str) -> None:
        self.counters["rejected"] += 1
        self.counters[f"rejected_{reason}"] += 1
        self.get_logger().warning(f"dropped ({reason}): {text}")

    def diagnostics_extra(self) -> dict:
        """Non-counter values for the diagnostics status (checkpoint path, current episode...)."""
        return {}

    def fault(self) -> str | None:
        """Why the node cannot do its job now (its diagnostics then say ERROR), or None."""
        return None

    def publish_diagnostics(self) -> None:
        self.send_diagnostics(self.counters, f"{self.counters['rejected']} rejected")

    def send_diagnostics(self, counters: dict, message: str) -> None:
        """Publish the status of ``counters`` with its level; ``message`` follows the level's reason."""
        before = self._diag_before[0] if self._diag_before else {}
        level, why = counters_level(counters, before, self.fault())
        status = counters_status(self.get_fully_qualified_name(), counters,
                                 message=f"{why}; {message}" if why else message,
                                 level=level, extra=self.diagnostics_extra(), hardware_id=self.hardware_id)
        self._diag_before.append(dict(counters))
        self._diag_pub.publish(diagnostics_array([status], self.get_clock().now().to_msg()))


BYTES_WAIT_S = 5.0
"""Seconds an announcement that matches no local file waits for its bytes on checkpoint_data before it is
refused (the two latched topics arrive in either order)."""


class EpisodeNode(LifecycleNodeMixin, CountedNode):
    """A CountedNode that follows the bridge's episodes and reloads its checkpoint (encoder_node, agent_node);
    a managed (lifecycle) node.

    Lifecycle (rclpy.lifecycle, the ~/change_state and ~/get_state services; ``ros2 lifecycle set``):
    unconfigured -> configure: load and validate the checkpoint (``configure``), create the publishers ->
    inactive -> activate: subscribe (``subscribe``), publish -> active -> deactivate: unsubscribe, publishers
    off -> inactive -> cleanup: drop the checkpoint, the publishers and the episode -> unconfigured. A failed
    configure (a missing or damaged checkpoint, one of another spec) logs CONFIGURE_FAILED and the reason,
    and the node stays unconfigured, alive, ready for another configure. shutdown (from any state): the
    node is finalized and its process exits. With ``autostart`` (default) the constructor configures and
    activates (``start_up``), so the node runs as a plain one; a failed configure is then a StartupError.
    Parameters are declared in the constructor, so they are there to read and set while unconfigured.
    Diagnostics run in every state (``state``: the lifecycle state).

    Keeps the current episode id and length and whether it ended. An announced checkpoint is loaded and
    validated at once (``load_checkpoint``; a bad one is rejected and the old one stays) and switched in
    (``use_checkpoint``) at the next episode boundary, so one episode runs on one checkpoint. Subclasses set
    ``env`` and ``checkpoint_path``, call ``declare_checkpoint_source`` and, last, ``start_up``, and define
    ``configure``, ``subscribe`` and ``release``.

    Where it is loaded from: the announced path when that file is here and has the announced SHA-256 (the
    trainer's disk), else the bytes on ``checkpoint_data`` with that SHA-256 (a robot elsewhere). A file here
    of another hash, or no bytes of the announced hash within BYTES_WAIT_S, is refused (logged, counted as
    ``rejected_checkpoint_hash``) and the old checkpoint stays. A bare-path announcement (no hash) loads the
    path, as one published by hand always has.

    Which files: any participant of the domain can announce, so a file is read only from under the
    ``checkpoint_dir`` directories (checkpoint.trusted_path: absolute, no ``..``, symlinks resolved); by
    default the directory of the checkpoint the node started with (the shipped data dir for the shipped
    one), which mpr_graph --train sets to the trainer's output directory. Any other path that is a file here
    is refused (``rejected_checkpoint_dir``), whatever its hash. The bytes have no file here, so the directory
    cannot vouch for them: their SHA-256 proves them whole, not who sent them (without DDS Security nothing
    can), so ``checkpoint_bytes:=false`` refuses them (``rejected_checkpoint_bytes``) on a node that shares
    the trainer's disk, as every node mpr_graph starts does.
    """

    def __init__(self, name: str, **kwargs):
        CountedNode.__init__(self, name, **kwargs)
        LifecycleNodeMixin.__init__(self)
        self._service_change_state.callback = self._checked_change_state(self._service_change_state.callback)
        self.autostart = declare(self, "autostart", True,
                                 "Configure and activate at start-up (the name nav2's lifecycle_manager "
                                 "uses); false: start unconfigured and wait for the transitions on "
                                 "~/change_state (mpr_graph drives them).")
        self.inputs: list = []
        """The subscriptions of the active state."""
        self.outputs: list = []
        """The lifecycle publishers of the configured states (on while active)."""
        self.episode: int | None = None
        self.episode_length = 0
        self.ended = True
        self.pending_checkpoint: tuple[str, str, object] | None = None
        self.checkpoint_sha256 = ""
        self.awaiting_bytes: tuple[CheckpointAnnouncement, float] | None = None
        """An announcement whose file is not here, and when it came."""
        self.received_bytes: tuple[str, bytes] | None = None
        """The latest checkpoint_data: (sha256, bytes)."""

    def declare_checkpoint_source(self, namespace: str = "") -> None:
        """Declare checkpoint_dir and checkpoint_bytes; the checkpoint topics are read under relative names
        (remappable), or in ``namespace`` when given, once the node is active."""
        dirs = declare(self, "checkpoint_dir", "", "Comma list of directories announced checkpoint files are "
                                                   "loaded from (symlinks resolved; others are refused); "
                                                   "empty = the directory of the starting checkpoint.")
        self.trusted_dirs = [Path(d.strip()) for d in dirs.split(",") if d.strip()]
        self.accept_bytes = declare(self, "checkpoint_bytes", True,
                                    "Load an announced checkpoint from its bytes on checkpoint_data when "
                                    "the file is not here (a robot that does not share the trainer's "
                                    "disk); false: files under checkpoint_dir only.")
        self.checkpoint_namespace = namespace
        self.create_timer(1.0, self.expire_announcement)

    def subscribe_checkpoints(self) -> None:
        def name(topic: str) -> str:
            return topic_in(self.checkpoint_namespace, topic) if self.checkpoint_namespace else topic
        self.listen(String, name("checkpoint"), self.on_checkpoint, LATCHED_QOS)
        self.listen(UInt8MultiArray, name("checkpoint_data"), self.on_checkpoint_data, LATCHED_QOS)

    # --- lifecycle ------------------------------------------------------------------------------
    def start_up(self) -> None:
        """The end of a subclass's constructor: with autostart, configure and activate (a failed configure
        raises StartupError, logged); else wait unconfigured."""
        if not self.autostart:
            self.get_logger().info("unconfigured (autostart false): waiting for configure on "
                                   f"{self.get_fully_qualified_name()}/change_state")
            return
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise StartupError(f"{self.get_name()} failed to configure")
        self.trigger_activate()

    def _checked_change_state(self, change_state):
        """rclpy's ~/change_state handler raises for a transition the current state has not (activate while
        unconfigured), and the exception ends the node: this one answers success false, as rclcpp does."""
        def checked(request, response):
            try:
                return change_state(request, response)
            except _rclpy.RCLError as err:
                self.get_logger().warning(f"transition {request.transition.id} {request.transition.label!r} "
                                          f"refused in state {self.lifecycle_state}: {err}")
                response.success = False
                return response
        return checked

    @property
    def lifecycle_state(self) -> str:
        """The current state's label (rclpy has no public accessor: its state machine's)."""
        return self._state_machine.current_state[1]

    def configure(self) -> None:
        """Load and validate what the node runs and create its publishers (``output``); raise
        ConfigureError, CheckpointError or ValueError naming what was wrong."""
        raise NotImplementedError

    def subscribe(self) -> None:
        """Create the subscriptions (``listen``) of the active state."""
        raise NotImplementedError

    def output(self, msg_type, topic: str, qos):
        """A lifecycle publisher: publishes only while the node is active; destroyed at cleanup."""
        pub = self.create_lifecycle_publisher(msg_type, topic, qos)
        self.outputs.append(pub)
        return pub

    def listen(self, msg_type, topic: str, callback, qos, robot_input: bool = False,
               raw: bool = False) -> None:
        """A subscription of the active state: destroyed at deactivate. ``robot_input``: one a robot feeds,
        its QoS overridable (subscribe_robot_input). ``raw``: the callback gets the serialized bytes."""
        subscribe = self.subscribe_robot_input if robot_input else self.create_subscription
        self.inputs.append(subscribe(msg_type, topic, callback, qos, raw=raw))

    def release(self) -> None:
        """Back to unconfigured: the publishers, the loaded checkpoint and the episode go. Subclasses drop
        what ``configure`` loaded and call this."""
        self.unsubscribe()
        for pub in self.outputs:
            self.destroy_lifecycle_publisher(pub)
        self.outputs = []
        self.episode, self.episode_length, self.ended = None, 0, True
        self.pending_checkpoint = self.awaiting_bytes = self.received_bytes = None
        self.checkpoint_sha256 = ""

    def unsubscribe(self) -> None:
        for sub in self.inputs:
            self.destroy_subscription(sub)
        self.inputs = []

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.configure()
        except (ConfigureError, CheckpointError, ValueError) as err:
            reason = str(err)
        except Exception as err:  # a bug: rclpy would turn it into ERROR and drop its traceback
            reason = f"{type(err).__name__}: {err}\n{traceback.format_exc()}"
        else:
            self.checkpoint_dirs = self.trusted_dirs or [Path(self.checkpoint_path).absolute().parent]
            return TransitionCallbackReturn.SUCCESS
        self.get_logger().error(f"{CONFIGURE_FAILED} {reason}")
        self.release()
        return TransitionCallbackReturn.FAILURE

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.subscribe()
        self.subscribe_checkpoints()
        return super().on_activate(state)  # turns the lifecycle publishers on

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        # an episode running now is not answered; the next episode_start is followed again
        self.unsubscribe()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.release()
        self.done = True  # finalized: nothing can bring the node back, so its process exits (code 0)
        return TransitionCallbackReturn.SUCCESS

    def load_checkpoint(self, path: str, data: bytes | None = None):
        """What this node runs, loaded from path (or from data, the file's bytes, which path then names);
        raises CheckpointError or ValueError when unusable."""
        raise NotImplementedError

    def use_checkpoint(self, loaded) -> None:
        """Start running what load_checkpoint returned."""
        raise NotImplementedError

    def on_checkpoint(self, msg) -> None:
        try:
            announced = parse_checkpoint_announcement(msg)
        except ContractError as err:
            self.reject("checkpoint", f"expected a checkpoint announcement; keeping {self.checkpoint_path}: "
                                      f"{err}")
            return
        self.awaiting_bytes = None
        path, sha256 = announced.path, announced.sha256
        real = None
        try:
            check_path_form(path, self.checkpoint_dirs)
            if sha256 is None or os.path.lexists(path):
                real = trusted_path(path, self.checkpoint_dirs)
        except UntrustedCheckpoint as err:
            self.reject("checkpoint_dir", f"{err}; keeping {self.checkpoint_path}")
            return
        if sha256 is None:
            self.load_announced(path, "", None, real)
            return
        if real is not None:
            try:
                here = file_sha256(real) if real.is_file() else "none (not a regular file)"
            except OSError as err:
                here = f"unreadable ({err})"
            if here == sha256:
                self.load_announced(path, sha256, None, real)
                return
            self.reject("checkpoint_hash", f"checkpoint {path} here has sha256 {here}, the announcement "
                                           f"{sha256}; not loading that file")
            if not self.accept_bytes:
                return
        if not self.accept_bytes:
            self.reject("checkpoint_bytes", f"checkpoint {path} is not a file here and this node takes no "
                                            f"checkpoint bytes (checkpoint_bytes false); keeping "
                                            f"{self.checkpoint_path}")
            return
        if self.received_bytes is not None and self.received_bytes[0] == sha256:
            self.load_announced(path, sha256, self.received_bytes[1])
        else:
            self.awaiting_bytes = (announced, time.monotonic())

    def on_checkpoint_data(self, msg) -> None:
        try:
            data, sha256 = parse_checkpoint_data(msg)
        except ContractError as err:
            self.reject("checkpoint_hash", f"checkpoint_data: {err}; keeping {self.checkpoint_path}")
            return
        self.counters["checkpoint_data_received"] += 1
        self.received_bytes = (sha256, data)
        if self.awaiting_bytes is not None and self.awaiting_bytes[0].sha256 == sha256:
            announced, _ = self.awaiting_bytes
            self.awaiting_bytes = None
            self.load_announced(announced.path, sha256, data)

    def expire_announcement(self) -> None:
        if self.awaiting_bytes is None or time.monotonic() - self.awaiting_bytes[1] < BYTES_WAIT_S:
            return
        announced, _ = self.awaiting_bytes
        self.awaiting_bytes = None
        self.reject("checkpoint_hash", f"checkpoint {announced.path} (sha256 {announced.sha256}): neither "
                                       f"the file nor bytes of that hash within {BYTES_WAIT_S:g} s; keeping "
                                       f"{self.checkpoint_path}")

    def load_announced(self, path: str, sha256: str, data: bytes | None, real: Path | None = None) -> None:
        """Load the announced checkpoint (from ``real``, the file's resolved path, or from data)."""
        try:
            loaded = self.load_checkpoint(str(real) if data is None else path, data)
        except (CheckpointError, ValueError) as err:
            self.reject("checkpoint", f"expected a readable {self.env} checkpoint; keeping "
                                      f"{self.checkpoint_path}: {err}")
            return
        self.counters["checkpoints_received"] += 1
        self.counters["checkpoints_from_bytes" if data is not None else "checkpoints_from_path"] += 1
        self.pending_checkpoint = (path, sha256, loaded)
        if self.between_episodes():
            self.swap_checkpoint()
        else:
            origin = "its bytes" if data is not None else "the file"
            self.get_logger().info(f"checkpoint {path} loaded from {origin}; switching at the next episode "
                                   f"start")

    def between_episodes(self) -> bool:
        """No episode is running, so a loaded checkpoint can be switched in at once."""
        return self.ended

    def swap_checkpoint(self) -> None:
        if self.pending_checkpoint is None:
            return
        self.checkpoint_path, self.checkpoint_sha256, loaded = self.pending_checkpoint
        self.pending_checkpoint = None
        self.use_checkpoint(loaded)
        self.counters["checkpoint_loads"] += 1

    def fault(self) -> str | None:
        return None if getattr(self, "checkpoint_path", None) else "no checkpoint loaded"

    def checkpoint_extra(self) -> dict:
        """The diagnostics values naming the checkpoint in use."""
        return {"checkpoint": self.checkpoint_path, "checkpoint_sha256": self.checkpoint_sha256,
                "episode": -1 if self.episode is None else self.episode, "state": self.lifecycle_state}

    def follow_episode(self, msg, follow=None) -> str | None:
        """Check an episode event against the current episode and move on with it.

        ``follow``: what holds the episode, length and ended (this node; an encoder serving several
        sources, the source's). Returns EPISODE_START or EPISODE_END when the event moved the episode on;
        None for a repeated episode_start (counted) or a rejected event (logged, counted). An episode_start
        below the current episode is the bridge's new run after a restart (counted as ``bridge_restarts``):
        the caller drops what it kept of the old run.
        """
        f = self if follow is None else follow
        try:
            event = parse_episode_event(msg)
        except ContractError as err:
            self.reject(err.reason, f"episode event: {err}")
            return None
        e = event["episode"]
        if event["kind"] == EPISODE_START:
            if e == f.episode:
                self.counters["duplicate_episode_start"] += 1
                return None
            if f.episode is not None and e < f.episode:
                # a bridge publishes its episodes in order on a reliable topic: one that goes back was
                # killed and started again, and numbers from 0 anew
                self.counters["bridge_restarts"] += 1
                self.get_logger().warning(f"episode_start for {e} after episode {f.episode}: the bridge "
                                          f"started again; following its new run")
            self.swap_checkpoint()
            f.episode, f.episode_length, f.ended = e, event["episode_length"], False
            self.counters["episodes_started"] += 1
            return EPISODE_START
        if e != f.episode:
            self.reject("unknown_episode",
                        f"episode_end for {e}, expected the current episode {f.episode}")
            return None
        f.ended = True
        self.counters["episodes_ended"] += 1
        self.swap_checkpoint()
        return EPISODE_END


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
STOP_DUMP_S = 5.0
"""Seconds after a stop signal at which a node still running dumps every thread's Python stack to stderr
(faulthandler, from its own C thread: it works even when the main thread is stuck in C++)."""


def run(node_cls, args=None) -> int:
    """Spin one node in this process: ``run_nodes((node_cls,), args)``."""
    return run_nodes((node_cls,), args)


def run_nodes(node_classes, args=None, link=None) -> int:
    """rclpy.init, spin the nodes on one executor until SIGINT / SIGTERM, an external shutdown or until one
    of them is ``done``; shut down.

    Several nodes in one process is ROS 2's composition: they keep their names, parameters and topics, and
    messages between them stay inside the process's DDS participant. The executor is the first node's
    (parameter ``executor``). ``link(*nodes)``, when given, runs once they are all made, before the first
    message.

    rclpy's own signal handlers are not installed: they shut the context down from another thread while the
    executor runs, which with the EventsExecutor races the main loop (a node can hang on SIGINT and then
    ignore SIGTERM). A stop signal here only sets a flag; the loop, which returns from
    ``spin_once`` at least every 0.1 s, sees it between callbacks, and the nodes are destroyed and the context
    shut down from the main thread, in order. Returns the largest exit code of the nodes; 1 when a
    constructor raised StartupError (already logged) or a parameter's value was refused (out of its range,
    logged)."""
    stopping = []

    def request_stop(signum, frame):
        if not stopping:
            faulthandler.dump_traceback_later(STOP_DUMP_S, exit=False)
        stopping.append(signum)

    previous = {sig: signal.signal(sig, request_stop) for sig in STOP_SIGNALS}
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    code = 0
    try:
        for node_cls in node_classes:
            nodes.append(node_cls())
        if link is not None:
            link(*nodes)
        executor = EXECUTORS[nodes[0].executor_kind]()
        for node in nodes:
            executor.add_node(node)
        while rclpy.ok() and not stopping and not any(node.done for node in nodes):
            executor.spin_once(timeout_sec=0.1)
        code = max(node.exit_code for node in nodes)
    except StartupError:
        code = 1
    except InvalidParameterValueException as err:  # a -p value out of its range or refused: no traceback
        rclpy.logging.get_logger("mpr_ros").error(f"cannot start: {err}")
        code = 1
    except ExternalShutdownException:
        pass
    finally:
        for node in nodes:
            try:
                node.publish_diagnostics()
            except Exception:  # context already shut down
                pass
            node.destroy_node()
        rclpy.try_shutdown()
        faulthandler.cancel_dump_traceback_later()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return code
