"""The ROS 2 graph in real processes: simulator_bridge + encoder_node + agent_node (+ a planner process).

Each graph gets its own ROS_DOMAIN_ID (localhost discovery only). A listener node in the pytest process
collects episode_end events and the nodes' diagnostics; the planner probe is a separate process.
"""
import json
import os
import signal
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String
import torch
from readouts import push_readout_stats
from thresholds import threshold

from msg_bridge.contract import (checkpoint_announcement, episode_event, pack_step, parse_counters,
                                 parse_episode_event)
from msg_bridge.qos import DIAGNOSTICS_QOS, EVENT_QOS, LATCHED_QOS, STEP_QOS
from mpr_ros.checkpoint import file_sha256, load_checkpoint, save_checkpoint
from mpr_ros.policy import SHIPPED_CHECKPOINT, load_learner, readings_in_process
from mpr_ros.simulation import Simulation, evaluate_in_process
from mpr_ros.envs.push import EGO_OBS_LABELS
from conftest import REPO, spin_until, start_node, start_process, stop_all

DOMAIN_BASE = 61 + (os.getpid() % 12) * 3  # 61..94; each of the 3 graphs of this run adds its offset 0..2
FAST = ["-p", "action_timeout:=2.0"]
INJECTED_EPISODE = 999  # the bad-input test's own episode_end for an unknown episode


def _domain(offset):
    return DOMAIN_BASE + offset


class Listener:
    """In-process node: episode events, observations (counted) and diagnostics of the graph in ``ns``."""

    def __init__(self, ns, domain):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = Node("test_listener", namespace=ns, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.ns = ns
        self.ends, self.starts, self.obs = [], [], 0
        self.diag = {}
        self.node.create_subscription(DiagnosticStatus, "episode", self._on_episode, EVENT_QOS)
        self.node.create_subscription(Float64MultiArray, "observation", self._on_obs, STEP_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, DIAGNOSTICS_QOS)

    def _on_episode(self, msg):
        event = parse_episode_event(msg)
        if event["episode"] == INJECTED_EPISODE:
            return
        (self.ends if event["kind"] == "episode_end" else self.starts).append(event)

    def _on_obs(self, msg):
        self.obs += 1

    def _on_diag(self, msg):
        for status in msg.status:
            self.diag[status.name] = (time.monotonic(), parse_counters(status))

    def spin_until(self, cond, timeout, what):
        spin_until(self.executor, cond, timeout, what)

    def wait_for_graph(self, subscribers, timeout=90):
        """Until encoder and agent (and planners) are discovered: obs subscribers, action publisher."""
        ns = self.ns.rstrip("/")
        self.spin_until(lambda: self.node.count_subscribers(f"{ns}/observation") >= 2 + subscribers
                        and self.node.count_publishers(f"{ns}/action") >= 1
                        and self.node.count_subscribers(f"{ns}/representation") >= subscribers
                        and self.node.count_publishers(f"{ns}/representation") >= 1, timeout, "the graph")

    def fresh_diag(self, name, timeout=10):
        """Counters of node ``name`` (fully qualified) published after now."""
        since = time.monotonic()
        self.spin_until(lambda: name in self.diag and self.diag[name][0] > since, timeout, f"diagnostics of "
                                                                                           f"{name}")
        return self.diag[name][1]

    def close(self):
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def run_graph(tmp_path, offset, ns="/mpr", bridge=(), encoder=(), agent=(), planner_episodes=0, during=None,
              episodes=5, timeout=150, domain=None):
    """Start encoder + agent (+ planner), wait for discovery, run the bridge to the end; return results.

    ``domain``: a ROS_DOMAIN_ID of the caller's own instead of this run's base + ``offset``."""
    domain = _domain(offset) if domain is None else domain
    log = open(tmp_path / "graph.log", "w")
    procs = [start_node("encoder_node", ns, list(encoder), domain, log),
             start_node("agent_node", ns, list(agent), domain, log)]
    planner_out = tmp_path / "planner.json"
    if planner_episodes:
        procs.append(start_process([str(REPO / "test" / "planner_probe.py"), str(planner_out),
                                    str(planner_episodes), "--ros-args", "-r", f"__ns:={ns}"], domain, log))
    listener = Listener(ns, domain)
    try:
        listener.wait_for_graph(2 if planner_episodes else 1)
        # encoder, agent, this listener (and the planner) subscribe to observation and episode
        subscribers = 4 if planner_episodes else 3
        bridge_proc = start_node("simulator_bridge", ns,
                                 ["-p", f"episodes:={episodes}", "-p", f"min_subscribers:={subscribers}",
                                  *FAST, *bridge], domain, log)
        procs.append(bridge_proc)
        if during is not None:
            listener.spin_until(lambda: listener.starts, 90, "the first episode_start")
            during(listener)
        listener.spin_until(lambda: len(listener.ends) >= episodes or bridge_proc.poll() is not None, timeout,
                            "the episodes")
        assert bridge_proc.wait(timeout=30) == 0, "simulator_bridge failed"
        listener.spin_until(lambda: len(listener.ends) >= episodes, 10, "episode_end events")
        # an episode_end can be taken before the observation published just ahead of it on another topic
        ended = [e["steps"] + 1 for e in listener.ends if e["status"] == "complete"]
        listener.spin_until(lambda: listener.obs >= sum(ended), 10, "the last observations")
        diag = {name: listener.fresh_diag(f"{ns.rstrip('/')}/{name}")
                for name in ("encoder_node", "agent_node")}
        if planner_episodes:
            procs[2].wait(timeout=30)
        return listener, diag, (json.loads(planner_out.read_text()) if planner_episodes else None)
    finally:
        listener.close()
        stop_all(procs)
        log.close()


def in_process(seed, opponents, episodes):
    torch.set_num_threads(1)  # the nodes run torch on one thread too
    learner, _ = load_learner(SHIPPED_CHECKPOINT)
    return evaluate_in_process(learner, Simulation("push", opponents, seed), episodes)


EPISODES = 20  # of the default graph: enough for the readout to say where d = 0.5 lies


@pytest.fixture(scope="module")
def default_graph(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("graph_default")
    return run_graph(tmp, 0, bridge=["-p", "seed:=0", "-p", "opponents:=0.5"], planner_episodes=EPISODES,
                     episodes=EPISODES)


def test_graph_agrees_with_in_process_evaluation(default_graph):
    listener, diag, _ = default_graph
    returns = [e["return"] for e in sorted(listener.ends, key=lambda e: e["episode"])]
    assert [e["status"] for e in listener.ends] == ["complete"] * EPISODES
    assert returns == in_process(0, "0.5", EPISODES)  # exact: lockstep, float32 phi and Q on both sides
    assert [e["opponent"] for e in listener.ends] == ["d=0.5"] * EPISODES
    # every observation processed exactly once: EPISODES x (25 + 1)
    assert listener.obs == 26 * EPISODES
    assert diag["encoder_node"]["observations_processed"] == 26 * EPISODES
    assert diag["encoder_node"]["rejected"] == 0
    assert diag["agent_node"]["actions_published"] == 25 * EPISODES
    assert diag["agent_node"]["final_observations"] == EPISODES


def test_planner_receives_representation_and_nearest_opponent(default_graph):
    _, _, planner = default_graph
    reps, nearest = planner["representations"], planner["nearest"]
    assert len(reps) == 26 * EPISODES and len(nearest) == 26 * EPISODES
    assert {tuple(r[2]) for r in reps} == {tuple(f"z_{i}" for i in range(32))}
    assert {r[3] for r in reps} == {32}
    assert sorted((r[0], r[1]) for r in reps) == [(e, t) for e in range(EPISODES)
                                                  for t in range(26)]
    known = {"d=0.1", "d=0.3", "d=0.75", "d=1"}
    for _, _, message, opponent, distance, novel in nearest:
        assert opponent in known and distance >= 0
        assert message == ("unknown" if novel else opponent)
    # the graph's readings are the checkpoint's readings in process, step by step
    learner, meta = load_learner(SHIPPED_CHECKPOINT)
    _, expected = readings_in_process(learner, meta, Simulation("push", "0.5", 0), EPISODES)
    got = {(episode, step): (opponent, distance, novel)
           for episode, step, _, opponent, distance, novel in nearest}
    for episode, readings in enumerate(expected):
        for step, r in readings.items():
            opponent, distance, novel = got[(episode, step)]
            assert (opponent, novel) == (r.opponent, r.novel), (episode, step)
            assert distance == pytest.approx(r.distance, rel=1e-6), (episode, step)


def test_shipped_checkpoint_places_the_unseen_opponent_between_its_neighbours():
    """d = 0.5 lies between d = 0.3 and d = 0.75, as in the study's MDS: most episodes against it read as one
    of the two, and the training defenders are named far above chance. In process, which the graph equals
    (above); thresholds from 20 seeds of episodes, where a zeroed phi (a constant readout) and a
    re-initialised one fall below the balanced accuracy's (results/test_distributions/)."""
    torch.set_num_threads(1)
    learner, meta = load_learner(SHIPPED_CHECKPOINT)
    stats = push_readout_stats(learner, meta, seed=0)
    assert stats["neighbour_readouts"] >= threshold("graph_readout", "neighbour_readouts"), stats
    assert stats["balanced_accuracy"] >= threshold("graph_readout", "balanced_accuracy"), stats


def test_graph_in_a_namespace_with_overrides(tmp_path):
    listener, diag, _ = run_graph(tmp_path, 1, ns="/robot1", episodes=2,
                                  bridge=["-p", "seed:=3", "-p", "opponents:=test"],
                                  encoder=["-p", "novelty_threshold:=0.05"], agent=["-p", "epsilon:=0.0"])
    assert [e["return"] for e in listener.ends] == in_process(3, "test", 2)
    assert diag["encoder_node"]["novelty_threshold"] == "0.05"
    assert diag["encoder_node"]["observations_processed"] == 52


def test_bad_input_is_counted_dropped_and_the_graph_goes_on(tmp_path, reliability):
    damaged = tmp_path / "damaged.safetensors"
    damaged.write_bytes(SHIPPED_CHECKPOINT.read_bytes()[:5000])
    tensors, metadata = load_checkpoint(SHIPPED_CHECKPOINT)
    other_env = tmp_path / "other_env.safetensors"
    save_checkpoint(other_env, tensors, {**metadata, "env": "football"})

    def inject(listener):
        node = listener.node
        e = listener.starts[0]["episode"]
        obs_pub = node.create_publisher(Float64MultiArray, "observation", STEP_QOS)
        act_pub = node.create_publisher(Float64MultiArray, "action", EVENT_QOS)
        ep_pub = node.create_publisher(DiagnosticStatus, "episode", EVENT_QOS)
        ck_pub = node.create_publisher(String, "checkpoint", LATCHED_QOS)
        listener.spin_until(lambda: obs_pub.get_subscription_count() >= 3
                            and act_pub.get_subscription_count() >= 1
                            and ck_pub.get_subscription_count() >= 2, 20, "matching")
        short = pack_step(e, 1, EGO_OBS_LABELS[:5], np.zeros(5))
        nan = pack_step(e, 1, EGO_OBS_LABELS, np.zeros(6))
        nan.data[3] = float("nan")
        long = pack_step(e, 1, EGO_OBS_LABELS, np.zeros(6))
        long.data.append(0.0)
        obs_pub.publish(short)
        obs_pub.publish(long)
        obs_pub.publish(nan)
        act_pub.publish(pack_step(e, 999, ("action",), [1.0]))
        ep_pub.publish(episode_event("episode_end", INJECTED_EPISODE, "d=0.5", "push", 25, ret=0.0, steps=25))
        for path in (damaged, other_env):
            ck_pub.publish(checkpoint_announcement(str(path), file_sha256(path)))
            need = 1 if path == damaged else 2
            listener.spin_until(lambda: all(listener.diag.get(f"/mpr/{n}", (0, {}))[1]
                                            .get("rejected_checkpoint", 0) >= need
                                            for n in ("encoder_node", "agent_node")),
                                20, f"rejection of {path.name}")
        node.destroy_publisher(ck_pub)

    trusted = ["-p", f"checkpoint_dir:={tmp_path}"]  # the damaged files are refused by their content
    listener, diag, _ = run_graph(tmp_path, 2, episodes=4, bridge=["-p", "seed:=1", "-p", "opponents:=0.5"],
                                  encoder=trusted, agent=trusted, during=inject)
    assert [e["return"] for e in listener.ends] == in_process(1, "0.5", 4)  # bad input changed nothing
    for name in ("encoder_node", "agent_node"):
        d = diag[name]
        assert d["rejected_wrong_labels"] == 1, d  # 5 labels instead of 6
        assert d["rejected_wrong_length"] == 1, d  # 6 labels, 7 values
        assert d["rejected_non_finite"] == 1, d
        assert d["rejected_unknown_episode"] == 1, d
        assert d["rejected_checkpoint"] == 2, d
        assert d["checkpoint"] == str(SHIPPED_CHECKPOINT)
    assert diag["encoder_node"]["observations_processed"] == 4 * 26
    bridge_log = (tmp_path / "graph.log").read_text()
    assert "dropped (action_wrong_step)" in bridge_log
    reliability("malformed or lying messages into a running graph", 5, 5,
                "an observation with 5 labels, with 7 values, with a NaN; an action for a step not asked; an "
                "episode_end of an unknown episode: each counted under its reason by encoder_node and "
                "agent_node, and the returns exactly the in-process evaluation's")
    reliability("a hostile or broken checkpoint announced to a running graph", 2, 2,
                "a truncated file and another env's checkpoint: refused by both nodes, which keep theirs")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_nodes_stop_cleanly_on_a_signal_while_observations_stream_in(tmp_path, sig):
    """A stop signal in the middle of the lockstep's traffic: encoder_node and agent_node exit 0 within 5 s,
    with no traceback and no stuck-stack dump (a node that ignores SIGINT and SIGTERM fails it)."""
    domain = _domain(1)
    log_path = tmp_path / "nodes.log"
    with open(log_path, "w") as log:
        procs = [start_node("encoder_node", "/mpr", [], domain, log),
                 start_node("agent_node", "/mpr", [], domain, log)]
        listener = Listener("/mpr", domain)
        try:
            listener.wait_for_graph(0)
            obs_pub = listener.node.create_publisher(Float64MultiArray, "observation", STEP_QOS)
            ep_pub = listener.node.create_publisher(DiagnosticStatus, "episode", EVENT_QOS)
            rng = np.random.default_rng(0)
            episode, step, signalled, deadline = 0, 0, None, time.monotonic() + 60
            while any(p.poll() is None for p in procs) and time.monotonic() < deadline:
                if step == 0:
                    ep_pub.publish(episode_event("episode_start", episode, "d=0.5", "push", 25))
                obs = rng.normal(size=len(EGO_OBS_LABELS))
                obs_pub.publish(pack_step(episode, step, EGO_OBS_LABELS, obs))
                episode, step = (episode + 1, 0) if step == 24 else (episode, step + 1)
                listener.executor.spin_once(timeout_sec=0.001)
                if signalled is None and episode == 4:
                    for p in procs:
                        p.send_signal(sig)
                    signalled = time.monotonic()
            stopped_after = time.monotonic() - signalled
        finally:
            listener.close()
            stop_all(procs)
    out = log_path.read_text()
    assert [p.returncode for p in procs] == [0, 0], out[-3000:]
    assert stopped_after < 5.0, out[-3000:]
    assert "Traceback" not in out and "Current thread" not in out, out[-3000:]
