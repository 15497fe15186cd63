"""encoder_node from its checkpoint alone, and the online trainer from the env_spec topic, on an env that
mpr_ros does not register (issue 12, part 3).

phi is fitted with fit.py on synthetic episodes of the made-up 'beacon' spec (test_spec.py) and written as a
representation-only checkpoint. encoder_node starts with nothing but ``-p checkpoint:=...`` and trainer_node
online with nothing but an output: no env, no start checkpoint. The test process plays the bridge: it
publishes the spec on the latched env_spec topic, then episodes on the contract's topics, and listens to the
representations, the nearest-opponent readings and the trainer's checkpoint announcement. Separate
processes over DDS, on a ROS_DOMAIN_ID of its own (170..179) with localhost discovery.
"""
import os
import time
from pathlib import Path

import rclpy
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String

from msg_bridge.contract import (env_spec_message, episode_event, pack_step, parse_checkpoint_announcement,
                                 parse_counters, parse_nearest_opponent, unpack_step)
from msg_bridge.qos import DIAGNOSTICS_QOS, EVENT_QOS, LATCHED_QOS, STEP_QOS
from mpr_ros.checkpoint import load_checkpoint
from mpr_ros.envs import description_from_spec, env_names, spec_identity
from mpr_ros.fit import FitConfig, fit, write_checkpoint
from mpr_ros.representation import PhiConfig
from test_spec import BEACON, beacon_episodes
from conftest import graph_env, start_node, stop_all

REPO = Path(__file__).resolve().parents[1]
DOMAIN = 170 + os.getpid() % 10  # 170..179: this module's own (test_graph draws from 61..94, recorder 1..60)
NS = "/beacon"
EPISODES = 6


def _env():
    return graph_env(DOMAIN)


def _node(name, args, log):
    return start_node(name, NS, args, DOMAIN, log)


def test_encoder_node_runs_a_spec_it_knows_only_from_its_checkpoint(tmp_path):
    assert "beacon" not in env_names()
    torch.set_num_threads(1)
    spec = description_from_spec(BEACON)
    result = fit(beacon_episodes(12, seed=4), FitConfig(epochs=2, batch_size=16,
                                                        phi=PhiConfig(hidden_size=16, embedding_dim=8)),
                 spec=spec)
    checkpoint = write_checkpoint(tmp_path / "beacon_phi.safetensors", result, env="beacon",
                                  obs_labels=spec.obs_labels)
    assert load_checkpoint(checkpoint)[1]["representation_only"] is True

    log = open(tmp_path / "nodes.log", "w")
    procs = [_node("encoder_node", ["-p", f"checkpoint:={checkpoint}"], log),
             _node("trainer_node", ["-p", f"output:={tmp_path / 'online.safetensors'}",
                                    "-p", "refit_every:=6", "-p", "epochs:=1"], log)]
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    node = Node("beacon_bridge", namespace=NS, context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    reps, readings, announced = {}, [], []
    node.create_subscription(Float64MultiArray, "representation",
                             lambda m: reps.__setitem__(unpack_step(m).key, unpack_step(m)), STEP_QOS)
    node.create_subscription(DiagnosticStatus, "nearest_opponent",
                             lambda m: readings.append(parse_nearest_opponent(m)), STEP_QOS)
    node.create_subscription(String, "checkpoint",
                             lambda m: announced.append(parse_checkpoint_announcement(m)), LATCHED_QOS)
    trainer_counters = {}

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name.endswith("trainer_node"):
                trainer_counters.update(parse_counters(status))

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, DIAGNOSTICS_QOS)
    spec_pub = node.create_publisher(String, "env_spec", LATCHED_QOS)
    episode_pub = node.create_publisher(DiagnosticStatus, "episode", EVENT_QOS)
    obs_pub = node.create_publisher(Float64MultiArray, "observation", STEP_QOS)
    joint_pub = node.create_publisher(Float64MultiArray, "joint_action", STEP_QOS)

    def spin_until(cond, timeout, what):
        deadline = time.monotonic() + timeout
        while not cond():
            assert all(p.poll() is None for p in procs), f"a node exited while waiting for {what}:\n" + \
                (tmp_path / "nodes.log").read_text()[-3000:]
            assert time.monotonic() < deadline, f"timed out waiting for {what}:\n" + \
                (tmp_path / "nodes.log").read_text()[-3000:]
            executor.spin_once(timeout_sec=0.05)

    try:
        spin_until(lambda: obs_pub.get_subscription_count() >= 2 and episode_pub.get_subscription_count() >= 2
                   and joint_pub.get_subscription_count() >= 1 and spec_pub.get_subscription_count() >= 1
                   and node.count_publishers(f"{NS}/representation") >= 1, 90, "encoder and trainer")
        spec_pub.publish(env_spec_message(BEACON))
        # the spec and the episodes travel on different topics: start once the trainer has the spec
        spin_until(lambda: trainer_counters.get("env_specs_received", 0) >= 1, 20, "the trainer's spec")
        t_len = BEACON["episode_length"]
        for e, ep in enumerate(beacon_episodes(2, seed=8)):
            episode_pub.publish(episode_event("episode_start", e, ep.label, "beacon", t_len))
            for t in range(t_len + 1):
                obs_pub.publish(pack_step(e, t, BEACON["obs_labels"], ep.obs[t]))
                if t < t_len:
                    joint_pub.publish(pack_step(e, t, spec.joint_action_labels,
                                                [ep.actions[t], ep.opponent_actions[t]]))
                spin_until(lambda: (e, t) in reps, 20, f"representation ({e}, {t})")
            episode_pub.publish(episode_event("episode_end", e, ep.label, "beacon", t_len, 0.0, t_len))
        spin_until(lambda: announced, 60, "the online trainer's checkpoint")
    finally:
        stop_all(procs)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        log.close()

    assert len(reps) == EPISODES * (t_len + 1)
    assert {r.labels for r in reps.values()} == {tuple(f"z_{i}" for i in range(8))}
    assert len(readings) == len(reps) and {r.opponent for r in readings} <= set(BEACON["opponents"])
    text = (tmp_path / "nodes.log").read_text()
    assert "representation only" in text and "env spec 'beacon'" in text
    # the online trainer learnt the spec from the topic alone and wrote it into its checkpoint
    assert "env spec from the env_spec topic: 'beacon'" in text
    assert trainer_counters.get("rejected", 0) == 0, trainer_counters
    _, metadata = load_checkpoint(Path(announced[-1].path))
    assert spec_identity(metadata["spec"]) == spec_identity(BEACON)
    assert metadata["representation_only"] is True and metadata["env"] == "beacon"
