"""Parameters, /diagnostics and QoS overrides against real node processes, driven the way ``ros2 param set``
and a robot's best-effort sensor stream do.

The test node feeds encoder_node and agent_node their inputs itself (episode_start, observations,
representations), so what a parameter changes is seen in what the node publishes next.
"""

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray

from msg_bridge.contract import (episode_event, pack_step, parse_counters, parse_nearest_opponent,
                                 unpack_step)
from msg_bridge.qos import DIAGNOSTICS_QOS, EVENT_QOS, STEP_QOS
from mpr_ros.envs.push import EGO_OBS_LABELS
from conftest import spin_for, spin_until, start_node, stop_all

DOMAIN = 131  # this module's own (the other graph tests use 1..125, 155..230)
LENGTH = 60
Z_LABELS = tuple(f"z_{i}" for i in range(32))
OBS = np.array([0.3, -0.2, 0.1, 0.4, 0.0, 0.0])


class Driver:
    """The test's node in DOMAIN: publishers into a namespace, what comes back, parameter clients."""

    def __init__(self):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN)
        self.node = Node("params_driver", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.diag = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, DIAGNOSTICS_QOS)

    def _on_diag(self, msg):
        for status in msg.status:  # every namespace's nodes share /diagnostics: by status name
            self.diag[status.name] = status

    def spin_until(self, cond, timeout, what):
        spin_until(self.executor, cond, timeout, what)

    def spin_for(self, seconds):
        spin_for(self.executor, seconds)

    def call(self, future, what):
        self.spin_until(future.done, 10, what)
        return future.result()

    def set_parameter(self, node, name, value):
        """What ``ros2 param set NODE NAME VALUE`` sends: SetParameters on NODE/set_parameters."""
        client = AsyncParameterClient(self.node, node)
        assert client.wait_for_services(timeout_sec=60), f"parameter services of {node}"
        result = self.call(client.set_parameters([Parameter(name, value=value)]), f"set {name}")
        return result.results[0]

    def get_parameter(self, node, name):
        client = AsyncParameterClient(self.node, node)
        return self.call(client.get_parameters([name]), f"get {name}").values[0]

    def close(self):
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    log = open(tmp_path_factory.mktemp("params") / "nodes.log", "w")
    procs = [start_node("agent_node", "/p_agent", [], DOMAIN, log),
             start_node("encoder_node", "/p_enc", [], DOMAIN, log),
             start_node("encoder_node", "/p_qos_on",
                        ["-p", "qos_overrides./p_qos_on/observation.subscription.reliability:=best_effort"],
                        DOMAIN, log),
             start_node("encoder_node", "/p_qos_off", [], DOMAIN, log)]
    driver = Driver()
    try:
        yield driver
    finally:
        driver.close()
        stop_all(procs)
        log.close()


def play_agent(driver, episode, steps=40):
    """One episode of identical inputs to agent_node, step by step; the actions it answered."""
    node = driver.node
    if not hasattr(driver, "agent_pubs"):
        driver.agent_pubs = {t: node.create_publisher(m, f"/p_agent/{t}", q) for t, m, q in (
            ("episode", DiagnosticStatus, EVENT_QOS), ("observation", Float64MultiArray, STEP_QOS),
            ("representation", Float64MultiArray, STEP_QOS))}
        driver.actions = {}

        def on_action(msg):
            step = unpack_step(msg)
            driver.actions[step.key] = step.values
        node.create_subscription(Float64MultiArray, "/p_agent/action", on_action, EVENT_QOS)
        driver.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in driver.agent_pubs.values())
                          and node.count_publishers("/p_agent/action") >= 1, 60, "agent_node")
    pubs = driver.agent_pubs
    pubs["episode"].publish(episode_event("episode_start", episode, "d=0.5", "push", LENGTH))
    for t in range(steps):
        pubs["observation"].publish(pack_step(episode, t, EGO_OBS_LABELS, OBS))
        pubs["representation"].publish(pack_step(episode, t, Z_LABELS, np.full(32, 0.1)))
        driver.spin_until(lambda: (episode, t) in driver.actions, 10, f"the action of {(episode, t)}")
    return [int(driver.actions[(episode, t)][0]) for t in range(steps)]


def test_live_epsilon_makes_the_agents_actions_random_from_the_next_step(graph):
    greedy = play_agent(graph, 0)
    assert len(set(greedy)) == 1, greedy  # the same input, the same greedy action
    result = graph.set_parameter("/p_agent/agent_node", "epsilon", 1.0)
    assert result.successful, result.reason
    assert graph.get_parameter("/p_agent/agent_node", "epsilon").double_value == 1.0
    uniform = play_agent(graph, 1)
    # 40 uniform draws of 5 actions: fewer than 3 distinct ones has probability < 1e-12
    assert len(set(uniform)) >= 3, uniform


def test_read_only_and_out_of_range_parameters_are_refused_with_a_reason(graph):
    result = graph.set_parameter("/p_agent/agent_node", "checkpoint", "/tmp/other.safetensors")
    assert not result.successful and "read-only" in result.reason and "checkpoint" in result.reason
    result = graph.set_parameter("/p_agent/agent_node", "epsilon", 1.5)
    assert not result.successful and "out of range" in result.reason, result.reason
    assert "Max: 1.0" in result.reason
    result = graph.set_parameter("/p_agent/agent_node", "epsilon", "high")
    assert not result.successful and "type" in result.reason.lower(), result.reason
    # the raw service, as `ros2 param set` calls it, answers the same
    client = graph.node.create_client(SetParameters, "/p_agent/agent_node/set_parameters")
    assert client.wait_for_service(timeout_sec=10)
    request = SetParameters.Request(parameters=[Parameter("seed", value=7).to_parameter_msg()])
    answer = graph.call(client.call_async(request), "set_parameters")
    assert not answer.results[0].successful and "read-only" in answer.results[0].reason
    value = graph.get_parameter("/p_agent/agent_node", "seed")
    assert value.integer_value == 0  # unchanged


def feed_encoder(driver, ns, episode, steps, reliability=ReliabilityPolicy.RELIABLE, wait=True):
    """Publish an episode of observations into ``ns``'s encoder; its nearest_opponent readings."""
    node = driver.node
    key = (ns, reliability)
    if key not in getattr(driver, "enc_pubs", {}):
        driver.enc_pubs = getattr(driver, "enc_pubs", {})
        obs_qos = QoSProfile(depth=1000, reliability=reliability)
        driver.enc_pubs[key] = (node.create_publisher(DiagnosticStatus, f"{ns}/episode", EVENT_QOS),
                                node.create_publisher(Float64MultiArray, f"{ns}/observation", obs_qos))
        driver.readings = getattr(driver, "readings", {})
        readings = driver.readings[ns] = {}

        def on_reading(msg):
            r = parse_nearest_opponent(msg)
            readings[(r.episode, r.step)] = r
        node.create_subscription(DiagnosticStatus, f"{ns}/nearest_opponent", on_reading, STEP_QOS)
        driver.spin_until(lambda: driver.enc_pubs[key][0].get_subscription_count() >= 1
                          and node.count_publishers(f"{ns}/nearest_opponent") >= 1, 60,
                          f"encoder_node in {ns}")
    episode_pub, obs_pub = driver.enc_pubs[key]
    if wait:  # a best-effort publisher drops what it sends before it has matched
        driver.spin_until(lambda: obs_pub.get_subscription_count() >= 1, 30, f"matching {ns}/observation")
    episode_pub.publish(episode_event("episode_start", episode, "d=0.5", "push", LENGTH))
    for t in range(steps):
        for _ in range(10 if wait else 1):
            # again when lost: best effort loses what comes before the subscription has matched the
            # publisher too (the encoder answers a repeated step from its cache)
            obs_pub.publish(pack_step(episode, t, EGO_OBS_LABELS, OBS))
            driver.spin_for(0.05)
            try:
                driver.spin_until(lambda: (episode, t) in driver.readings[ns] or not wait, 1.0, "")
                break
            except AssertionError:
                continue
    return [driver.readings[ns].get((episode, t)) for t in range(steps)]


def test_live_novelty_threshold_changes_the_encoders_readout(graph):
    def threshold(value):
        result = graph.set_parameter("/p_enc/encoder_node", "novelty_threshold", value)
        assert result.successful, result.reason

    threshold(1e9)
    far = feed_encoder(graph, "/p_enc", 0, 5)
    assert not any(r.novel for r in far) and {r.opponent for r in far} <= {"d=0.1", "d=0.3", "d=0.75", "d=1"}
    threshold(1e-9)
    near = feed_encoder(graph, "/p_enc", 1, 5)
    assert all(r.novel for r in near), near  # every reading farther than 1e-9 from its reference
    assert [r.distance for r in near] == pytest.approx([r.distance for r in far])  # the same phi, inputs
    graph.spin_until(lambda: "/p_enc/encoder_node" in graph.diag
                     and dict((kv.key, kv.value) for kv in graph.diag["/p_enc/encoder_node"].values)
                     .get("novelty_threshold") == "1e-09", 10, "the new threshold in diagnostics")


def test_best_effort_stream_reaches_the_encoder_only_with_the_qos_override(graph):
    on = feed_encoder(graph, "/p_qos_on", 0, 5, ReliabilityPolicy.BEST_EFFORT)
    assert all(r is not None for r in on), on
    off = feed_encoder(graph, "/p_qos_off", 0, 5, ReliabilityPolicy.BEST_EFFORT, wait=False)
    graph.spin_for(2.0)
    assert off == [None] * 5  # a reliable subscription does not match a best-effort publisher
    pub = graph.enc_pubs[("/p_qos_off", ReliabilityPolicy.BEST_EFFORT)][1]
    assert pub.get_subscription_count() == 0
    graph.spin_until(lambda: "/p_qos_off/encoder_node" in graph.diag, 10, "diagnostics")
    assert parse_counters(graph.diag["/p_qos_off/encoder_node"]).get("observations_received", 0) == 0
    # the override is read-only, as rclpy declares it
    result = graph.set_parameter("/p_qos_on/encoder_node",
                                 "qos_overrides./p_qos_on/observation.subscription.reliability", "reliable")
    assert not result.successful and "read-only" in result.reason


def test_diagnostics_on_the_absolute_topic_with_hardware_id_and_warn_on_drops(graph):
    graph.spin_until(lambda: {"/p_agent/agent_node", "/p_enc/encoder_node", "/p_qos_on/encoder_node",
                              "/p_qos_off/encoder_node"} <= set(graph.diag), 20, "every node's status")
    status = graph.diag["/p_qos_off/encoder_node"]
    assert status.hardware_id.endswith(":/p_qos_off") and status.level == DiagnosticStatus.OK
    bad = graph.node.create_publisher(Float64MultiArray, "/p_qos_off/observation", STEP_QOS)
    graph.spin_until(lambda: bad.get_subscription_count() >= 1, 10, "matching")
    bad.publish(pack_step(0, 0, EGO_OBS_LABELS[:5], OBS[:5]))  # a label short: rejected and dropped
    graph.spin_until(lambda: graph.diag["/p_qos_off/encoder_node"].level == DiagnosticStatus.WARN, 10,
                     "WARN after the drop")
    status = graph.diag["/p_qos_off/encoder_node"]
    assert status.message.startswith("rejected +1"), status.message
    assert graph.diag["/p_enc/encoder_node"].level == DiagnosticStatus.OK  # the other encoder


def test_a_value_out_of_range_at_start_is_refused_naming_the_range(tmp_path):
    log_path = tmp_path / "agent.log"
    with open(log_path, "w") as log:
        proc = start_node("agent_node", "/p_bad", ["-p", "epsilon:=1.5"], DOMAIN + 1, log)
        assert proc.wait(timeout=60) == 1
    text = log_path.read_text()
    assert "cannot start: " in text and "epsilon out of range Min: 0.0, Max: 1.0" in text, text
    assert "Traceback" not in text
