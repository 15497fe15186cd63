"""adapter_node in real processes: tools/push_robot.py publishes Push as Odometry/Twist/Bool topics ->
adapter_node -> a listener in this process checks the contract it publishes, and that an input gone silent
gives no message for that time, a counted drop and an aborted episode; encoder_node, unchanged, encodes
every observation the adapter publishes; an adapter whose executor is held for several periods still samples
every tick from the messages that arrived before it."""
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from msg_bridge.contract import parse_counters, parse_episode_event, unpack_step
from msg_bridge.qos import DIAGNOSTICS_QOS, EVENT_QOS, STEP_QOS
from mpr_ros.envs.push import EGO_OBS_LABELS
from mpr_ros.nodes.adapter_node import AdapterNode
from mpr_ros.nodes.common import EXECUTORS
from msg_bridge.bag.schema import message_class

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tools"))
import push_robot  # noqa: E402
from conftest import graph_env  # noqa: E402

DOMAIN = 199  # the other graph tests use 1..96
RATE_HZ = 4
"""Slower than Push's 10 Hz so that a loaded machine's pause of the robot process (a message may come up to
0.9 periods late, push_robot.py; stale after 2) does not abort an episode: 275 ms to spare, not 110."""


def domain_env():
    return graph_env(DOMAIN)


def test_typed_topics_through_adapter_node(tmp_path):
    config = yaml.safe_load((REPO / "config" / "push_robot.yaml").read_text())
    config["rate_hz"] = RATE_HZ
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(config))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    node = Node("adapter_listener", namespace="/mpr", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    got = {"observation": [], "joint_action": [], "episode": [], "diag": {}, "representation": []}
    node.create_subscription(Float64MultiArray, "observation",
                             lambda m: got["observation"].append(unpack_step(m, EGO_OBS_LABELS)), STEP_QOS)
    node.create_subscription(Float64MultiArray, "joint_action", lambda m: got["joint_action"].append(
        unpack_step(m, ("ego_action", "opponent_action"))), STEP_QOS)
    node.create_subscription(Float64MultiArray, "representation",
                             lambda m: got["representation"].append(unpack_step(m).key), STEP_QOS)
    node.create_subscription(DiagnosticStatus, "episode",
                             lambda m: got["episode"].append(parse_episode_event(m)), EVENT_QOS)

    def on_diag(msg):
        for s in msg.status:
            got["diag"][s.name] = parse_counters(s)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, DIAGNOSTICS_QOS)
    log = open(tmp_path / "adapter.log", "w")
    adapter = subprocess.Popen([sys.executable, "-m", "mpr_ros.nodes.adapter_node", "--ros-args", "-r",
                                "__ns:=/mpr", "-p", f"config:={tmp_path / 'map.yaml'}"], cwd=REPO,
                               env=domain_env(), stdout=log, stderr=subprocess.STDOUT)
    encoder = subprocess.Popen([sys.executable, "-m", "mpr_ros.nodes.encoder_node", "--ros-args", "-r",
                                "__ns:=/mpr"], cwd=REPO, env=domain_env(), stdout=log,
                               stderr=subprocess.STDOUT)
    robot = None
    try:
        deadline = time.monotonic() + 60
        while (node.count_publishers("/mpr/observation") < 1 or node.count_subscribers("/mpr/observation") < 2
               or node.count_publishers("/mpr/representation") < 1):
            assert time.monotonic() < deadline, "adapter_node and encoder_node did not come up"
            executor.spin_once(timeout_sec=0.05)
        robot = subprocess.Popen([sys.executable, str(REPO / "tools" / "push_robot.py"), "live", "--episodes",
                                  "3", "--seed", "1", "--rate-hz", str(RATE_HZ), "--stall", "1"], cwd=REPO,
                                 env=domain_env(), stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 90
        while robot.poll() is None or len([e for e in got["episode"] if e["kind"] == "episode_end"]) < 3:
            assert time.monotonic() < deadline, f"episodes seen: {got['episode']}"
            executor.spin_once(timeout_sec=0.05)
        since = time.monotonic()
        while time.monotonic() - since < 1.5:  # one more diagnostics status
            executor.spin_once(timeout_sec=0.05)
    finally:
        for p in (robot, adapter, encoder):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
                p.wait(timeout=10)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        log.close()
    print((tmp_path / "adapter.log").read_text())
    played = push_robot.play(3, seed=1)
    ends = {e["episode"]: e for e in got["episode"] if e["kind"] == "episode_end"}
    starts = {e["episode"]: e for e in got["episode"] if e["kind"] == "episode_start"}
    assert sorted(ends) == sorted(starts) == [0, 1, 2]
    for e in (0, 2):
        assert ends[e]["status"] == "complete" and ends[e]["steps"] == 25
        assert starts[e]["opponent"] == played[e].label and starts[e]["env"] == "push"
        obs = sorted((s for s in got["observation"] if s.episode == e), key=lambda s: s.step)
        assert [s.step for s in obs] == list(range(26))
        np.testing.assert_allclose(np.stack([s.values for s in obs]), played[e].ego_obs, atol=1e-6)
        joint = sorted((s for s in got["joint_action"] if s.episode == e), key=lambda s: s.step)
        assert [s.step for s in joint] == list(range(25))
        assert [tuple(map(int, s.values)) for s in joint] == list(zip(played[e].ego_actions,
                                                                      played[e].opponent_actions))
        assert abs(ends[e]["return"] - played[e].rewards.sum()) < 1e-9
    # episode 1: /other/odom silent for samples 5..8: the sample at step 6 is the first without it within
    # 2 periods; nothing after it is published for the episode, which ends aborted
    assert ends[1]["status"] == "aborted"
    assert sorted(s.step for s in got["observation"] if s.episode == 1) == list(range(6))
    # encoder_node read the adapter's stream as the bridge's: one representation per observation
    assert sorted(got["representation"]) == sorted(s.key for s in got["observation"])
    counters = got["diag"]["/mpr/adapter_node"]
    assert counters["rejected_stale"] == 1 and counters["episodes_aborted"] == 1
    assert counters["episodes_complete"] == 2


HELD_FROM, HELD_TICKS = 8, 5
"""The in-process test holds the adapter's executor through ticks 8..12 of the episode (5 periods)."""


@pytest.mark.parametrize("executor", ["single", "events"])
def test_a_tick_run_late_samples_the_messages_that_arrived_before_it(tmp_path, executor):
    """adapter_node in this process, its executor not spun for 5 periods of an episode (as a slow callback or
    a pause of the interpreter holds it), on either executor: the messages that arrived meanwhile are sampled,
    with their reception times, at the ticks they precede, and the episode completes with the env's
    observations (stamped when their callbacks ran, as the node stamped them before, the pause made them
    stale and aborted the episode)."""
    config = yaml.safe_load((REPO / "config" / "push_robot.yaml").read_text())
    config["rate_hz"] = RATE_HZ
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(config))
    ctx = rclpy.Context()
    rclpy.init(args=["--ros-args", "-r", "__ns:=/mpr", "-p", f"config:={tmp_path / 'map.yaml'}", "-p",
                     f"executor:={executor}"], context=ctx, domain_id=DOMAIN)
    try:
        adapter = AdapterNode(context=ctx)
        assert adapter.received_stamps and adapter.executor_kind == executor
        robot = Node("push_robot", context=ctx)
        pubs = {topic: robot.create_publisher(message_class(kind), topic, 100)
                for topic, kind in push_robot.TOPICS.items()}
        listener = Node("adapter_listener", context=ctx)
        got = {"observation": [], "episode": []}
        listener.create_subscription(Float64MultiArray, "observation", lambda m: got["observation"].append(
            unpack_step(m, EGO_OBS_LABELS)), STEP_QOS)
        listener.create_subscription(DiagnosticStatus, "episode",
                                     lambda m: got["episode"].append(parse_episode_event(m)), EVENT_QOS)
        spinner = EXECUTORS[adapter.executor_kind](context=ctx)
        for node in (adapter, listener):
            spinner.add_node(node)
        deadline = time.monotonic() + 30
        while not all(p.get_subscription_count() for p in pubs.values()) \
                or adapter.pubs["observation"].get_subscription_count() < 1:
            assert time.monotonic() < deadline, "the adapter and the listener did not match"
            spinner.spin_once(timeout_sec=0.05)
        period = int(1e9 / RATE_HZ)
        start = (time.time_ns() // period + 2) * period
        held = [start + tick * period - period // 2 for tick in (HELD_FROM, HELD_FROM + HELD_TICKS)]
        played = push_robot.play(1, seed=3)
        for stamp, topic, msg in push_robot.typed_messages(played, period, start, stamp_header=True):
            while (now := time.time_ns()) < stamp:
                if held[0] <= now < held[1]:
                    time.sleep(min(stamp - now, held[1] - now) / 1e9)
                else:
                    spinner.spin_once(timeout_sec=min(stamp - now, 10 ** 7) / 1e9)
            pubs[topic].publish(msg)
        deadline = time.monotonic() + 3 * period / 1e9
        while time.monotonic() < deadline or not any(e["kind"] == "episode_end" for e in got["episode"]):
            assert time.monotonic() < deadline + 10, f"episode events: {got['episode']}"
            spinner.spin_once(timeout_sec=0.01)
        counters = dict(adapter.counters)
        spinner.shutdown()
        for node in (adapter, robot, listener):
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    end = next(e for e in got["episode"] if e["kind"] == "episode_end")
    obs = sorted((s for s in got["observation"] if s.episode == end["episode"]), key=lambda s: s.step)
    assert end["status"] == "complete" and end["steps"] == 25, (end, counters)
    assert counters.get("rejected_stale", 0) == 0
    assert [s.step for s in obs] == list(range(26))
    np.testing.assert_allclose(np.stack([s.values for s in obs]), played[0].ego_obs, atol=1e-6)
