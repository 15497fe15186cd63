"""encoder_node and agent_node as managed (lifecycle) nodes, driven through their lifecycle services
(lifecycle_msgs ChangeState, GetState) from this process, checked by what they publish in each state; a
failed configure; mpr_graph stopping at one."""
import subprocess
import sys
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from msg_bridge.contract import episode_event, pack_step, parse_counters, unpack_step
from msg_bridge.qos import DIAGNOSTICS_QOS, EVENT_QOS, STEP_QOS
from mpr_ros.checkpoint import load_checkpoint, save_checkpoint
from mpr_ros.envs.push import EGO_OBS_LABELS
from mpr_ros.nodes.lifecycle import LifecycleClient
from mpr_ros.policy import SHIPPED_CHECKPOINT
from conftest import graph_env, spin_for, spin_until, start_node, stop_all

DOMAIN = 140  # 140..142: this module's own (the other graph tests use 1..135 and 155..230)
MANUAL = ["-p", "autostart:=false"]
LENGTH = 25


class Driver:
    """In-process node: the lifecycle clients of the nodes in ``ns``, a stand-in bridge publishing episode
    events and observations, and what comes back (representations, actions, diagnostics)."""

    def __init__(self, ns, domain, nodes):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = Node("test_lifecycle", namespace=ns, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.ns = ns
        self.clients = {n: LifecycleClient(self.node, self.executor, f"{ns}/{n}") for n in nodes}
        self.reps, self.actions, self.diag = [], [], {}
        self.node.create_subscription(Float64MultiArray, "representation",
                                      lambda m: self.reps.append(unpack_step(m).key), STEP_QOS)
        self.node.create_subscription(Float64MultiArray, "action",
                                      lambda m: self.actions.append(unpack_step(m).key), EVENT_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, DIAGNOSTICS_QOS)
        self.obs_pub = self.node.create_publisher(Float64MultiArray, "observation", STEP_QOS)
        self.ep_pub = self.node.create_publisher(DiagnosticStatus, "episode", EVENT_QOS)
        self.rng = np.random.default_rng(0)

    def _on_diag(self, msg):
        for status in msg.status:
            self.diag[status.name] = (time.monotonic(), parse_counters(status))

    def spin_until(self, cond, timeout, what):
        spin_until(self.executor, cond, timeout, what)

    def spin_for(self, seconds):
        spin_for(self.executor, seconds)

    def states(self):
        return {n: c.state(10.0) for n, c in self.clients.items()}

    def change(self, transition):
        return {n: c.change(transition, 60.0) for n, c in self.clients.items()}

    def play(self, episode, steps):
        """episode_start, then the observations of steps 0..steps-1."""
        self.ep_pub.publish(episode_event("episode_start", episode, "d=0.5", "push", LENGTH))
        self.spin_for(0.2)  # the start first: observations ahead of it would wait for it anyway
        for t in range(steps):
            self.obs_pub.publish(pack_step(episode, t, EGO_OBS_LABELS, self.rng.normal(size=6)))
            self.executor.spin_once(timeout_sec=0.01)

    def change_by_id(self, name, transition_id):
        """A ChangeState request by transition id (as nav2's lifecycle_manager sends), not by label."""
        client = self.node.create_client(ChangeState, f"{self.ns}/{name}/change_state")
        assert client.wait_for_service(timeout_sec=30)
        future = client.call_async(ChangeState.Request(transition=Transition(id=transition_id)))
        self.executor.spin_until_future_complete(future, timeout_sec=30)
        self.node.destroy_client(client)
        return future.result().success

    def fresh_diag(self, name, timeout=10):
        since = time.monotonic()
        full = f"{self.ns}/{name}"
        self.spin_until(lambda: full in self.diag and self.diag[full][0] > since, timeout,
                        f"diagnostics of {full}")
        return self.diag[full][1]

    def close(self):
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def count(driver, topic, kind):
    counter = driver.node.count_publishers if kind == "publishers" else driver.node.count_subscribers
    return counter(f"{driver.ns}/{topic}")


def test_the_transitions_decide_what_encoder_and_agent_do(tmp_path):
    """unconfigured: nothing published or subscribed; configure -> inactive: publishers, still nothing
    published; activate -> active: a representation and an action for each observation; deactivate ->
    inactive: nothing; cleanup -> unconfigured, publishers gone; configure and activate again: it plays;
    shutdown: the processes exit."""
    ns = "/lc"
    log_path = tmp_path / "nodes.log"
    with open(log_path, "w") as log:
        procs = [start_node(n, ns, MANUAL, DOMAIN, log) for n in ("encoder_node", "agent_node")]
        driver = Driver(ns, DOMAIN, ("encoder_node", "agent_node"))
        try:
            for client in driver.clients.values():
                assert client.wait_for_services(90.0), log_path.read_text()
            assert driver.states() == {"encoder_node": "unconfigured", "agent_node": "unconfigured"}
            assert driver.fresh_diag("encoder_node")["state"] == "unconfigured"
            driver.play(0, 5)
            driver.spin_for(1.0)
            assert driver.reps == [] and driver.actions == []
            assert count(driver, "representation", "publishers") == 0
            assert count(driver, "observation", "subscribers") == 0

            assert driver.change("configure") == {"encoder_node": True, "agent_node": True}
            assert driver.states() == {"encoder_node": "inactive", "agent_node": "inactive"}
            driver.spin_until(lambda: count(driver, "representation", "publishers") == 1
                              and count(driver, "action", "publishers") == 1, 30, "the publishers")
            driver.play(0, 5)
            driver.spin_for(1.0)
            assert driver.reps == [] and driver.actions == []
            assert count(driver, "observation", "subscribers") == 0

            assert driver.change("activate") == {"encoder_node": True, "agent_node": True}
            assert driver.states() == {"encoder_node": "active", "agent_node": "active"}
            driver.spin_until(lambda: driver.obs_pub.get_subscription_count() == 2
                              and driver.ep_pub.get_subscription_count() == 2, 30, "the subscriptions")
            driver.play(1, 10)
            driver.spin_until(lambda: len(driver.actions) == 10, 30, "10 actions")
            assert driver.reps == [(1, t) for t in range(10)]
            assert driver.actions == [(1, t) for t in range(10)]
            diag = driver.fresh_diag("encoder_node")
            assert diag["state"] == "active" and diag["observations_processed"] == 10, diag

            assert driver.change("deactivate") == {"encoder_node": True, "agent_node": True}
            assert driver.states() == {"encoder_node": "inactive", "agent_node": "inactive"}
            driver.play(2, 10)
            driver.spin_for(1.5)
            assert len(driver.reps) == 10 and len(driver.actions) == 10  # none since
            assert driver.fresh_diag("agent_node")["state"] == "inactive"

            assert driver.change("cleanup") == {"encoder_node": True, "agent_node": True}
            assert driver.states() == {"encoder_node": "unconfigured", "agent_node": "unconfigured"}
            driver.spin_until(lambda: count(driver, "representation", "publishers") == 0
                              and count(driver, "action", "publishers") == 0, 30, "the publishers to go")

            # configured anew from the parameters: the episodes of before are forgotten
            assert driver.change("configure") == {"encoder_node": True, "agent_node": True}
            assert driver.change("activate") == {"encoder_node": True, "agent_node": True}
            driver.spin_until(lambda: driver.obs_pub.get_subscription_count() == 2
                              and driver.ep_pub.get_subscription_count() == 2
                              and count(driver, "representation", "publishers") == 1, 30, "the graph again")
            driver.play(0, 3)
            driver.spin_until(lambda: len(driver.actions) == 13, 30, "3 more actions")
            assert driver.reps[10:] == [(0, 0), (0, 1), (0, 2)]
            assert all(p.poll() is None for p in procs)

            assert driver.change("shutdown") == {"encoder_node": True, "agent_node": True}
            assert [p.wait(timeout=10) for p in procs] == [0, 0]  # finalized: the processes end
        finally:
            driver.close()
            stop_all(procs)
    out = log_path.read_text()
    assert [p.returncode for p in procs] == [0, 0], out[-3000:]
    assert "Traceback" not in out and "[ERROR]" not in out, out[-3000:]


def test_a_failed_configure_leaves_the_node_unconfigured_and_alive(tmp_path):
    """A damaged checkpoint (encoder_node) and one of another env (agent_node): configure fails with the
    reason logged, the node stays unconfigured and answers; with the file repaired, configure succeeds.
    With autostart, the same failure ends the process with code 1 and one error line."""
    ns = "/lc_bad"
    damaged = tmp_path / "damaged.safetensors"
    damaged.write_bytes(SHIPPED_CHECKPOINT.read_bytes()[:5000])
    tensors, metadata = load_checkpoint(SHIPPED_CHECKPOINT)
    other_env = tmp_path / "other_env.safetensors"
    save_checkpoint(other_env, tensors, {**metadata, "env": "football"})
    log_path, autostart_log = tmp_path / "nodes.log", tmp_path / "autostart.log"
    with open(log_path, "w") as log, open(autostart_log, "w") as plain:
        procs = [start_node("encoder_node", ns, [*MANUAL, "-p", f"checkpoint:={damaged}"], DOMAIN + 1, log),
                 start_node("agent_node", ns, [*MANUAL, "-p", f"checkpoint:={other_env}"], DOMAIN + 1, log)]
        autostarted = start_node("encoder_node", "/lc_plain", ["-p", f"checkpoint:={damaged}"], DOMAIN + 2,
                                 plain)
        driver = Driver(ns, DOMAIN + 1, ("encoder_node", "agent_node"))
        try:
            for client in driver.clients.values():
                assert client.wait_for_services(90.0), log_path.read_text()
            assert driver.change("configure") == {"encoder_node": False, "agent_node": False}
            assert driver.states() == {"encoder_node": "unconfigured", "agent_node": "unconfigured"}
            assert driver.change("activate") == {"encoder_node": False, "agent_node": False}  # not configured
            # by id, a transition the state has not: rclpy's own handler would raise and end the node
            assert not driver.change_by_id("encoder_node", Transition.TRANSITION_ACTIVATE)
            assert driver.states() == {"encoder_node": "unconfigured", "agent_node": "unconfigured"}
            assert all(p.poll() is None for p in procs)
            assert count(driver, "representation", "publishers") == 0
            assert driver.fresh_diag("encoder_node")["state"] == "unconfigured"

            damaged.write_bytes(SHIPPED_CHECKPOINT.read_bytes())  # repaired: the same path loads now
            assert driver.clients["encoder_node"].change("configure", 60.0)
            assert driver.clients["encoder_node"].state(10.0) == "inactive"
            assert autostarted.wait(timeout=90) == 1
        finally:
            driver.close()
            stop_all([*procs, autostarted])
    out = log_path.read_text()
    errors = [line for line in out.splitlines() if "[ERROR]" in line]
    assert len(errors) == 2, out
    assert any("[lc_bad.encoder_node]: configure failed: checkpoint" in e and str(damaged) in e
               and "not a readable safetensors file" in e for e in errors), out
    assert any("[lc_bad.agent_node]: configure failed:" in e and str(other_env) in e and "football" in e
               for e in errors), out
    assert "Traceback" not in out
    plain_out = autostart_log.read_text()
    plain_errors = [line for line in plain_out.splitlines() if "[ERROR]" in line]
    assert len(plain_errors) == 1 and "configure failed: checkpoint" in plain_errors[0], plain_out
    assert "Traceback" not in plain_out


def test_mpr_graph_stops_at_a_failed_configure_naming_the_node_and_the_reason(tmp_path):
    damaged = tmp_path / "damaged.safetensors"
    damaged.write_bytes(SHIPPED_CHECKPOINT.read_bytes()[:5000])
    proc = subprocess.run([sys.executable, "-m", "mpr_ros.nodes.launch", "--episodes", "1", "--ns",
                           "/lc_graph", "--checkpoint", str(damaged), "--no-monitor"], cwd=tmp_path,
                          env=graph_env(DOMAIN), capture_output=True, text=True, timeout=240)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert (f"[launch] /lc_graph/encoder_node (encoder_node): configure failed: checkpoint {damaged} is not "
            f"a readable safetensors file") in out, out
    assert "started simulator_bridge" not in out, out
