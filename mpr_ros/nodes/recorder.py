"""recorder: writes the graph's topics to a bag (rosbag2's Jazzy MCAP layout), as serialized bytes.

rosbag2 is not on PyPI, so the package records its own bags: ``ros2 bag record -s mcap`` on a full ROS 2
install writes the same layout, and either kind of bag trains phi (trainer_node --bags).

Subscribes (relative names, remappable) to every topic of msg_bridge.contract.TOPIC_TYPES, or the
``topics`` parameter's subset, with ``raw=True``: each message arrives as the CDR bytes the publisher sent
and is written as it is (never deserialized or re-serialized). Each topic's channel is added at its first
message, with the offered QoS profiles of the publishers then matched (as rosbag2 records them).

Executor and time stamps: the EventsExecutor (``executor``, default ``events``), whose wait and dispatch run
in C++. On the SingleThreadedExecutor the recorder spent 3.4 times the CPU per message
(bench/recorder_cost.py: 206 us against 61 us, most of it the executor's Python per take, while
BagWriter.write costs ~1.5 us), so one recorder for four robots fell behind when its share of two cores
dropped, and lost what the queues could no longer hold. ``timestamps``: ``middleware`` (default) writes
log_time = the middleware's receive time and publish_time = the publisher's source time (int ns, both on the
system clock), from the message info that take_message returns anyway (on either executor:
CountedNode.subscribe_with_info). ``receive`` writes the recorder's own
system clock (time.time_ns()) at the take as both, as rosbag2 did before it read send times: the choice for
a middleware without source times, or an rclpy whose executor no longer passes the tuple. Middleware is the
default because reading a bag's episodes sorts by publish_time (msg_bridge.bag.episodes), and the source
time is the publishing order whatever order the recorder took its topics in after a stall.

QoS of the subscriptions: the reliability and durability the contract gives each topic
(msg_bridge.qos.TOPIC_QOS), keep_last with a queue of at least ``RECORD_DEPTH``, as deep as the deepest
writer's history among the recorded topics (STEP_QOS and EVENT_QOS, 1000). A reliable writer keeps what the
recorder has not acknowledged, up to its own history, so a recorder stalled for a few seconds (SIGSTOP in
test_recorder_stall.py) still gets everything when it runs again; the recorder's queue then holds what the
writers send on. KEEP_ALL here would not hold more across a stall (the writers' keep_last histories are the
limit), and would make a recorder that falls behind for good withhold acknowledgements instead.

A fleet: ``namespaces:=[/robot1,/robot2]`` (or a comma list) subscribes to the topics in each namespace; each
source's topics keep their own namespaced names in the one bag (/robot1/observation, /robot2/observation;
/clock once), so a reader assembles each namespace's episodes apart (msg_bridge.bag.episodes). ``wait_for``
then waits for a publisher of each listed topic in every namespace.

Discovery between the recorder and each other node takes its own time (under load, longer than the start of
the first episode), so with ``wait_for`` the recorder logs ``RECORDER_READY`` (mpr_ros.nodes.graph) once every
listed topic has a matched publisher, and mpr_graph starts the bridge only then.

The writer closes a chunk at ``chunk_size`` bytes or ``flush_interval`` seconds, so a killed recorder loses
at most that; on shutdown (Ctrl-C, SIGINT from the launcher) it closes the bag: summary, footer,
metadata.yaml. ``output`` must not exist yet (or be an empty directory): nothing is written over, except
with ``append:=true`` (what mpr_graph gives a respawned recorder), which adds the next file
(``<bag>_<n>.mcap``) to the bag there, metadata.yaml listing every file.

A write that fails (a full disk) ends the bag at its last whole chunk (BagWriter: cut back, closed with a
summary when that still fits): the recorder logs one error naming the bag and the space left, then counts
and drops what arrives (``dropped_write_failed``) and keeps running, so nothing else in the graph notices.

    python -m mpr_ros.nodes.recorder --ros-args -r __ns:=/mpr -p output:=bags/run1
"""
from __future__ import annotations

import sys
import time
from functools import partial

from rclpy.qos import QoSProfile

from msg_bridge.bag import BagWriter
from msg_bridge.bag.schema import message_class
from msg_bridge.bag.writer import COMPRESSIONS, DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_INTERVAL
from msg_bridge.contract import TOPIC_TYPES
from msg_bridge.errors import BagError
from msg_bridge.qos import TOPIC_QOS, describe
from mpr_ros.nodes.common import CountedNode, declare, declare_namespaces, run, topic_in
from mpr_ros.nodes.parameters import INT_MAX
from mpr_ros.nodes.graph import RECORDER_READY

NODE_NAME = "recorder"
RECORD_DEPTH = 1000
MIDDLEWARE, RECEIVE = "middleware", "receive"


def record_qos(profile: QoSProfile) -> QoSProfile:
    """The contract's profile for a topic with a queue deep enough for a recorder."""
    return QoSProfile(history=profile.history, depth=max(profile.depth, RECORD_DEPTH),
                      reliability=profile.reliability, durability=profile.durability)


def parse_topics(text: str) -> list[str]:
    """'observation,episode' -> the listed topics of the contract ('' = all of them)."""
    names = [t.strip() for t in text.split(",") if t.strip()] or list(TOPIC_TYPES)
    unknown = [t for t in names if t not in TOPIC_TYPES]
    if unknown:
        raise ValueError(f"unknown topics {unknown}; the graph's topics are {', '.join(TOPIC_TYPES)}")
    return names


class Recorder(CountedNode):
    """Raw subscriptions -> BagWriter; the bag is closed in destroy_node."""

    def __init__(self):
        super().__init__(NODE_NAME)
        output = declare(self, "output", "", "Bag directory to create (must not exist, or be empty).")
        topics = declare(self, "topics", "", "Comma list of the graph's topics to record; empty = all of "
                                             f"them ({', '.join(TOPIC_TYPES)}).")
        chunk_size = declare(self, "chunk_size", DEFAULT_CHUNK_SIZE,
                             "Bytes of messages per MCAP chunk; a full chunk is written out at once.",
                             value_range=(1, INT_MAX))
        flush_interval = declare(self, "flush_interval", DEFAULT_FLUSH_INTERVAL,
                                 "Seconds a chunk may stay open before it is written out (what a crash can "
                                 "lose at most).", value_range=(0.001, 3600.0))
        compression = declare(self, "compression", "zstd", f"Chunk compression: {', '.join(COMPRESSIONS)}.")
        wait_for = declare(self, "wait_for", "", "Comma list of recorded topics whose publishers must be "
                                                 "matched before the recorder logs that it is ready (the "
                                                 "launcher starts the bridge then).")
        append = declare(self, "append", False, "Add the next file to the bag at output when it exists "
                                                "(a restarted recorder) instead of refusing it.")
        self.timestamps = declare(self, "timestamps", MIDDLEWARE,
                                  f"Each message's log_time and publish_time: {MIDDLEWARE!r} (the "
                                  f"middleware's receive time and the publisher's source time) or "
                                  f"{RECEIVE!r} (both the recorder's clock when it takes the message).")
        if self.timestamps not in (MIDDLEWARE, RECEIVE):
            raise ValueError(f"timestamps must be {MIDDLEWARE!r} or {RECEIVE!r}, got {self.timestamps!r}")
        namespaces = declare_namespaces(self, "are recorded")
        if not output:
            raise ValueError("parameter 'output' (the bag directory to create) is required")
        self.names = parse_topics(topics)
        self.wait_for = [t.strip() for t in wait_for.split(",") if t.strip()]
        if set(self.wait_for) - set(self.names):
            raise ValueError(f"wait_for names topics that are not recorded: "
                             f"{sorted(set(self.wait_for) - set(self.names))}")
        self.writer = BagWriter(output, chunk_size=chunk_size, flush_interval=flush_interval,
                                compression=compression, on_flush=self.on_flush, append=append)
        self.channels: dict[str, int] = {}
        self.full_names: dict[str, str] = {}
        """Each subscribed topic (as created) -> its resolved name, the bag's topic."""
        self.relative: dict[str, str] = {}
        """Each subscribed topic -> its contract name (TOPIC_TYPES' key)."""
        self.received_key: dict[str, str] = {}
        """Each subscribed topic -> its counter (received_<contract name>), named once, not per message."""
        self.raw_subscriptions = {}
        for name in self.names:
            # without namespaces, relative names (remappable), as before; absolute ones (/clock) once
            created = ([topic_in(ns, name) for ns in namespaces] if namespaces and not name.startswith("/")
                       else [name])
            for topic in created:
                self.full_names[topic] = self.resolve_topic_name(topic)
                self.relative[topic] = name
                self.received_key[topic] = f"received_{name.lstrip('/')}"
                self.raw_subscriptions[topic] = self.subscribe_raw(topic, name)
        self.wait_for = [t for t in self.raw_subscriptions if self.relative[t] in self.wait_for]
        self.ready_timer = self.create_timer(0.1, self.check_ready)
        self.flush_timer = self.create_timer(min(0.25, flush_interval / 2), self.maybe_flush)
        self.get_logger().info(
            f"recording {len(self.names)} topics to {self.writer.path} (chunks of {chunk_size} bytes or "
            f"{flush_interval} s, {compression}): "
            + ", ".join(f"{full} [{describe(record_qos(TOPIC_QOS[self.relative[t]]))}]"
                        for t, full in self.full_names.items()))

    def check_ready(self) -> None:
        if all(self.raw_subscriptions[t].get_publisher_count() >= 1 for t in self.wait_for):
            self.ready_timer.cancel()
            self.get_logger().info(f"{RECORDER_READY} {', '.join(self.wait_for) or '(none asked)'}")

    def add_channel(self, topic: str) -> int:
        full, name = self.full_names[topic], self.relative[topic]
        offered = [info.qos_profile for info in self.get_publishers_info_by_topic(full)]
        channel = self.writer.add_topic(full, TOPIC_TYPES[name], offered or [TOPIC_QOS[name]])
        self.channels[topic] = channel
        return channel

    def subscribe_raw(self, topic: str, name: str):
        """A raw subscription to ``topic`` whose callback takes what its executor and ``timestamps`` give."""
        qos, cls = record_qos(TOPIC_QOS[name]), message_class(TOPIC_TYPES[name])
        if self.timestamps == RECEIVE:
            return self.create_subscription(cls, topic, partial(self.on_data, topic), qos, raw=True)
        return self.subscribe_with_info(cls, topic, partial(self.on_message, topic), qos, raw=True)

    def on_message(self, topic: str, data: bytes, info: dict) -> None:
        self.record(topic, data, info["received_timestamp"], info["source_timestamp"])

    def on_data(self, topic: str, data: bytes) -> None:
        now = time.time_ns()  # the system clock, as the middleware's receive time is
        self.record(topic, data, now, now)

    def record(self, topic: str, data: bytes, log_time: int, publish_time: int) -> None:
        self.counters[self.received_key[topic]] += 1
        if self.writer.failed:
            self.counters["dropped_write_failed"] += 1
            return
        try:
            channel = self.channels.get(topic)
            if channel is None:
                channel = self.add_channel(topic)
            self.writer.write(channel, data, log_time, publish_time)
        except BagError as err:
            self.write_failed(err)
            return
        self.counters["messages_written"] += 1

    def maybe_flush(self) -> None:
        if self.writer.failed:
            return
        try:
            self.writer.maybe_flush()
        except BagError as err:
            self.write_failed(err)

    def fault(self) -> str | None:
        return f"recording stopped: {self.writer.failed}" if self.writer.failed else None

    def write_failed(self, err: BagError) -> None:
        self.counters["write_failures"] += 1
        self.get_logger().error(f"{err}; recording stopped, the rest of the graph goes on")

    def on_flush(self, stats) -> None:
        self.counters["chunks_flushed"] = stats.chunks
        self.counters["messages_flushed"] = stats.messages

    def destroy_node(self) -> None:
        try:
            path = self.writer.close()
        except BagError as err:
            path = self.writer.path
            self.write_failed(err)
        text = (f"closed bag {path}: {self.writer.stats.messages} messages on {len(self.channels)} "
                f"topics, {self.writer.stats.chunks} chunks")
        if self.context.ok():
            self.get_logger().info(text)
        else:  # after Ctrl-C the logger's rosout publisher is gone; the line still belongs in the log
            print(f"[INFO] [{self.get_name()}]: {text}", file=sys.stderr, flush=True)
        super().destroy_node()


def main(args=None) -> int:
    return run(Recorder, args)


if __name__ == "__main__":
    raise SystemExit(main())
