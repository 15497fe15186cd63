"""adapter_node: the topic contract from a robot's own typed topics, mapped by a YAML config.

    adapter_node --ros-args -r __ns:=/mpr -p config:=config/push_robot.yaml
    adapter_node convert --config config/push_robot.yaml TYPED_BAG CONTRACT_BAG [--namespace /mpr]

Subscribes to the config's typed topics (absolute names, their types from the config) and publishes, in its
namespace, what simulator_bridge publishes: observation, joint_action, reward (when the config maps one;
Float64MultiArray, STEP_QOS) and episode (DiagnosticStatus, EVENT_QOS), with the env's labels, so
encoder_node, trainer_node and the recorder run on it unchanged; diagnostics (1 Hz counters). The mapping and
the sampling are msg_bridge.adapter's (docs/adapter.md; the sampled topics are subscribed raw and their
fields read from the CDR bytes): samples on the clock's grid of ``rate_hz`` (or at
each message of the config's ``trigger`` topic) from the latest message of every input; an input silent for
2 periods makes that sample a logged, counted drop (``rejected_stale``) and aborts the episode. On the grid,
messages carry the middleware's reception time, so a tick the executor runs late still sees what arrived
before it.

A config that cannot be used (a field path the type lacks, a non-numeric field, an unknown type, labels or
action spaces other than the env's), or a typed topic already advertised with another type, stops the node at
start with one line saying what was wrong; a topic that later appears with another type is logged and counted
(``rejected_topic_type``). ``convert`` runs the same sampling over a bag of the typed topics (their log times
as the clock) and writes a contract bag that ``trainer_node --bags`` fits from.
"""
from __future__ import annotations

import argparse
import json
import sys
from functools import partial
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray

from msg_bridge import qos
from msg_bridge.adapter import AdapterConfigError, Sampler, convert_bag, describe, load_config
from msg_bridge.bag.schema import full_type, message_class
from msg_bridge.errors import BagError
from mpr_ros.envs import env_spec
from mpr_ros.nodes.common import CountedNode, StartupError, declare, run
from mpr_ros.nodes.parameters import INT_MAX

NODE_NAME = "adapter_node"
INPUT_DEPTH = 100


def load(path: str):
    """The config at path, checked against its env's description when mpr_ros describes that env."""
    import yaml

    try:
        env = (yaml.safe_load(Path(path).read_text(encoding="utf-8")) or {}).get("env")
    except (OSError, yaml.YAMLError, AttributeError):
        env = None  # load_config names the problem
    try:
        spec = env_spec(str(env)) if env is not None else None
    except ValueError:
        spec = None  # an env mpr_ros does not describe: the config's own labels
    return load_config(path, spec), spec


class AdapterNode(CountedNode):
    """Typed subscriptions -> msg_bridge.adapter.Sampler -> contract publishers."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        path = declare(self, "config", "", "The adapter's YAML config (docs/adapter.md).")
        first = declare(self, "first_episode", 0, "Id of the first episode published.",
                        value_range=(0, INT_MAX))
        source = declare(self, "source", "", "The name the episode events carry as their source (as "
                                             "simulator_bridge's); empty = the node's namespace.")
        best_effort = declare(self, "best_effort", False,
                              "Subscribe to the typed topics best-effort (matches best-effort and reliable "
                              "publishers; may lose messages) instead of reliable.")
        try:
            if not path:
                raise AdapterConfigError("parameter 'config' (the adapter's YAML config) is required")
            self.config, spec = load(path)
        except AdapterConfigError as e:
            self.get_logger().error(f"cannot start: {e}")
            raise StartupError(str(e)) from None
        mismatch = self.type_mismatches()
        if mismatch:
            self.get_logger().error(f"cannot start: {mismatch[0]}")
            raise StartupError(mismatch[0])
        self.sampler = Sampler(self.config, first, source or self.get_namespace())
        self.pubs = {
            "observation": self.create_publisher(Float64MultiArray, "observation", qos.STEP_QOS),
            "joint_action": self.create_publisher(Float64MultiArray, "joint_action", qos.STEP_QOS),
            "episode": self.create_publisher(DiagnosticStatus, "episode", qos.EVENT_QOS),
        }
        if self.config.reward is not None:
            self.pubs["reward"] = self.create_publisher(Float64MultiArray, "reward", qos.STEP_QOS)
        input_qos = QoSProfile(depth=INPUT_DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
                               else ReliabilityPolicy.RELIABLE)
        # sampled topics arrive as CDR bytes, whose fields msg_bridge.adapter.CdrFields reads without building
        # the rclpy message (most of a sample's cost otherwise); episode events as messages
        # on the grid, messages are stamped with the middleware's reception time and held until the next tick,
        # which first takes what is still queued: a tick the executor runs late (a slow callback, a pause of
        # the interpreter) still sees every message that arrived before it. Sim time has no reception time.
        self.received_stamps = self.config.trigger is None and not self.get_parameter("use_sim_time").value
        self.held: list[tuple[int, int, str, object]] = []
        self.raw_topics = set(self.config.inputs)
        self.subs = {}
        for topic, kind in self.config.topics.items():
            callback = partial(self.on_received if self.received_stamps else self.on_input, topic)
            self.subs[topic] = self.subscribe_robot_input(message_class(kind), topic, callback, input_qos,
                                                          with_info=self.received_stamps,
                                                          raw=topic in self.raw_topics)
        self.reported_types: set[str] = set()
        self.type_timer = self.create_timer(1.0, self.check_types)
        self.tick_timer = None
        if self.config.trigger is None:
            period = self.config.period_ns
            # first wake-up on the next grid tick, so that each later one comes just after its tick
            delay = period - self.get_clock().now().nanoseconds % period
            self.align_timer = self.create_timer(delay / 1e9, self.start_ticks)
        self.get_logger().info(f"{describe(self.config)}; publishing in {self.get_namespace()}"
                               + ("" if spec else f" (env {self.config.env!r} is not described by mpr_ros: "
                                                  f"labels from the config)"))

    def type_mismatches(self) -> list[str]:
        advertised = dict(self.get_topic_names_and_types())
        out = []
        for topic, kind in self.config.topics.items():
            others = [t for t in advertised.get(topic, []) if full_type(t) != kind]
            if others:
                out.append(f"topic {topic} is advertised as {', '.join(others)}, the config expects {kind}")
        return out

    def check_types(self) -> None:
        for text in self.type_mismatches():
            if text not in self.reported_types:
                self.reported_types.add(text)
                self.reject("topic_type", f"{text}; its messages are not received")

    def start_ticks(self) -> None:
        self.destroy_timer(self.align_timer)
        self.tick_timer = self.create_timer(self.config.period_ns / 1e9, self.on_tick)
        self.on_tick()

    def on_tick(self) -> None:
        now = self.get_clock().now().nanoseconds
        if self.received_stamps:
            self.take_queued()
            # several topics' messages in the order they arrived, not the order their callbacks ran
            for stamp, _, topic, msg in sorted(self.held):
                self.emit(self.receive(topic, msg, stamp))
            self.held.clear()
        self.emit(self.sampler.advance(now))

    def take_queued(self) -> None:
        """Hold every message still queued on a subscription (what the executor would run next)."""
        for topic, sub in self.subs.items():
            while True:
                # rclpy's executor takes a message the same way (Executor._take_subscription)
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None:
                    break
                self.on_received(topic, *taken)

    def on_input(self, topic: str, msg) -> None:
        self.emit(self.receive(topic, msg, self.get_clock().now().nanoseconds))

    def on_received(self, topic: str, msg, info) -> None:
        stamp = info.get("received_timestamp") or self.get_clock().now().nanoseconds
        self.held.append((stamp, len(self.held), topic, msg))

    def receive(self, topic: str, msg, stamp: int):
        if topic in self.raw_topics:  # CDR bytes
            return self.sampler.receive_raw(topic, msg, stamp)
        return self.sampler.receive(topic, msg, stamp)

    def emit(self, outputs) -> None:
        for o in outputs:
            if o.role == "drop":
                self.reject(o.reason, o.text)
            else:
                self.pubs[o.role].publish(o.msg)
                self.counters[f"{o.role}_published"] += 1
        for key, value in self.sampler.counters.items():
            if not key.startswith("dropped"):
                self.counters[key] = value


def convert_main(argv) -> int:
    ap = argparse.ArgumentParser(prog="adapter_node convert",
                                 description="A bag of typed robot topics -> a contract bag (trainer_node "
                                             "--bags fits from it), sampled as adapter_node samples live.")
    ap.add_argument("--config", required=True, help="the adapter's YAML config")
    ap.add_argument("--namespace", default="/mpr", help="namespace of the contract topics written")
    ap.add_argument("in_bag")
    ap.add_argument("out_bag")
    args = ap.parse_args(argv)
    try:
        config, _ = load(args.config)
        report = convert_bag(config, args.in_bag, args.out_bag, args.namespace)
    except (AdapterConfigError, BagError) as e:
        print(f"adapter_node convert: {e}", file=sys.stderr)
        return 1
    print(json.dumps(report, indent=1))
    return 0


def main(args=None) -> int:
    argv = sys.argv[1:] if args is None else list(args)
    if argv[:1] == ["convert"]:
        return convert_main(argv[1:])
    return run(AdapterNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
