"""A recorder the machine stalls loses nothing: SIGSTOPped while two robots' topics bring a burst of known
messages, then SIGCONTed, it records every one, and every episode assembles from the bag.

The burst is 300 steps per robot on each per-step topic (what ~7 s of a fleet's steps bring), published with
the contract's QoS (msg_bridge.qos.TOPIC_QOS) while the recorder cannot take anything: each reliable writer
keeps what the recorder has not acknowledged, up to its history's depth, and sends it on when the recorder
runs again. (With action's history 100 deep, as it was, 160-200 of each robot's 300 actions were
overwritten.)
"""
import os
import signal
import time
from collections import Counter

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor

from msg_bridge.bag import BagReader
from msg_bridge.bag.episodes import JOINT_ACTION_LABELS, read_bag
from msg_bridge.bag.schema import message_class
from msg_bridge.contract import (EPISODE_END, EPISODE_START, TOPIC_TYPES, episode_event,
                                 nearest_opponent_status, pack_step, parse_counters, unpack_step_cdr)
from msg_bridge.qos import DIAGNOSTICS_QOS, TOPIC_QOS
from mpr_ros.nodes.graph import RECORDER_READY
from conftest import spin_for, spin_until, start_node, stop_all

DOMAIN = 223  # this module's own (the other graph tests use 1..221, 225..232)
ROBOTS = ("/robot1", "/robot2")
TOPICS = ("observation", "joint_action", "reward", "representation", "action", "nearest_opponent", "episode")
EPISODES, LENGTH = 30, 10  # 300 steps per robot: deeper than action's old history of 100
LABELS = ("x", "y")
STALL_S = 3.0


def burst(pubs) -> Counter:
    """Publish EPISODES episodes per robot as a bridge, encoder and agent do; the count per topic."""
    sent = Counter()

    def send(ns, topic, msg):
        pubs[ns, topic].publish(msg)
        sent[f"{ns}/{topic}"] += 1

    for episode in range(EPISODES):
        for ns in ROBOTS:
            send(ns, "episode", episode_event(EPISODE_START, episode, "d=0.5", "push", LENGTH))
        for step in range(LENGTH + 1):
            for ns in ROBOTS:
                send(ns, "observation", pack_step(episode, step, LABELS, [0.1 * step, 1.0]))
                send(ns, "representation", pack_step(episode, step, ("z0", "z1"), [0.5, 0.5]))
                send(ns, "nearest_opponent", nearest_opponent_status(episode, step, "d=0.5", 0.1, False))
                if step < LENGTH:
                    send(ns, "action", pack_step(episode, step, ("action",), [1.0]))
                    send(ns, "joint_action", pack_step(episode, step, JOINT_ACTION_LABELS, [1.0, 2.0]))
                    send(ns, "reward", pack_step(episode, step, ("reward",), [0.5]))
        for ns in ROBOTS:
            send(ns, "episode", episode_event(EPISODE_END, episode, "d=0.5", "push", LENGTH, ret=5.0,
                                              steps=LENGTH))
    return sent


def test_a_recorder_stopped_during_a_burst_records_every_message(tmp_path):
    bag = tmp_path / "stalled"
    log_path = tmp_path / "recorder.log"
    topics = ",".join(TOPICS)
    rclpy.init(domain_id=DOMAIN)
    node = rclpy.create_node("stall_probe")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    written = {}

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name.endswith("/recorder"):
                written["n"] = parse_counters(status).get("messages_written", 0)

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, DIAGNOSTICS_QOS)
    pubs = {(ns, t): node.create_publisher(message_class(TOPIC_TYPES[t]), f"{ns}/{t}", TOPIC_QOS[t])
            for ns in ROBOTS for t in TOPICS}
    with open(log_path, "w") as log:
        recorder = start_node("recorder", "/", ["-p", f"output:={bag}", "-p", f"topics:={topics}",
                                                "-p", f"wait_for:={topics}", "-p", "flush_interval:=0.2",
                                                "-p", f"namespaces:=[{','.join(ROBOTS)}]"], DOMAIN, log)
        try:
            spin_until(executor, lambda: RECORDER_READY in log_path.read_text(), 60,
                       "the recorder's ready line")
            spin_until(executor, lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()), 30,
                       "the recorder's subscriptions matched here")
            spin_for(executor, 0.5)
            os.kill(recorder.pid, signal.SIGSTOP)
            try:
                sent = burst(pubs)
                spin_for(executor, STALL_S)  # the writers keep (and resend) what the recorder has not taken
            finally:
                os.kill(recorder.pid, signal.SIGCONT)
            # until its 1 Hz diagnostics count every message written, or 30 s; then the bag says what is lost
            deadline = time.monotonic() + 30
            while written.get("n", 0) < sum(sent.values()) and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
        finally:
            stop_all([recorder])
            node.destroy_node()
            rclpy.shutdown()
    text = log_path.read_text()
    assert recorder.returncode == 0, text[-3000:]
    reader = BagReader(bag)
    assert reader.complete, reader.describe()
    got = Counter()
    keys = {}
    for m in reader.messages():
        got[m.topic] += 1
        if m.topic.endswith(("/observation", "/action")):
            s = unpack_step_cdr(m.data)
            keys.setdefault(m.topic, set()).add((s.episode, s.step))
    assert got == sent, {t: (sent[t], got[t]) for t in sent if sent[t] != got[t]}
    for ns in ROBOTS:  # each step once: none lost, none twice
        assert len(keys[f"{ns}/action"]) == EPISODES * LENGTH
        assert len(keys[f"{ns}/observation"]) == EPISODES * (LENGTH + 1)
    episodes = read_bag(bag)
    assert Counter(e.source for e in episodes.episodes) == {ns: EPISODES for ns in ROBOTS}, episodes.counters
