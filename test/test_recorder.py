"""Recording the live graph, a recorder killed mid-run, and offline training back into the graph.

One graph (``mpr_graph --record``: bridge, encoder, agent, recorder A) plus a second recorder B that is
SIGKILLed while the graph plays; then phi is trained offline from bags/ and drives the graph against d = 0.5.
Each run gets its own ROS_DOMAIN_ID and localhost discovery.
"""
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import String
import torch
from readouts import push_readout_stats
from thresholds import threshold

from msg_bridge.bag import BagReader
from msg_bridge.bag.cli import reindex
from msg_bridge.bag.episodes import read_bag
from msg_bridge.bag.metadata import read_metadata
from msg_bridge.contract import TOPIC_TYPES, CheckpointAnnouncement, parse_checkpoint_announcement
from msg_bridge.qos import LATCHED_QOS
from mpr_ros.checkpoint import file_sha256
from mpr_ros.envs import env_spec, spec_dict
from mpr_ros.fit import FitConfig
from mpr_ros.nodes.bag_training import fit_from_bags
from mpr_ros.policy import SHIPPED_CHECKPOINT, episode_readouts, load_learner, readings_in_process
from mpr_ros.simulation import Simulation, evaluate_in_process
from conftest import graph_env

REPO = Path(__file__).resolve().parents[1]
DOMAIN = 1 + (os.getpid() * 7 + 13) % 60  # 1..60; test_graph uses 61..94
EPISODES = 30
SEED = 5
KILL_AFTER_EPISODES = 3  # SIGKILL recorder B once its flushed chunks hold this many complete episodes
# (seed 5 draws d=0.75, d=0.3, d=1 first: B's bag then holds two labels or more, enough to train)
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def _env():
    return graph_env(DOMAIN)


def _popen(args, log):
    return subprocess.Popen([sys.executable, *args], cwd=REPO, env=_env(), stdout=log,
                            stderr=subprocess.STDOUT,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _whole_episodes(path) -> tuple[int, int]:
    """(complete episodes, their distinct labels) in the flushed part of a bag being written.

    Complete, not just ended: a recorder started before the graph can match the bridge's joint_action and
    reward a moment after its first episode began, and that episode then lacks steps.
    """
    try:
        episodes = read_bag(path).episodes
    except Exception:  # the file may not exist yet, or hold no whole record yet
        return 0, 0
    return len(episodes), len({e.label for e in episodes})


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("recorder")
    clean, killed = tmp / "clean", tmp / "killed"
    log_b = open(tmp / "recorder_b.log", "w")
    log_graph = open(tmp / "graph.log", "w")
    rec_b = _popen(["-m", "mpr_ros.nodes.recorder", "--ros-args", "-r", "__ns:=/mpr",
                    "-p", f"output:={killed}", "-p", "flush_interval:=0.1",
                    "-p", "topics:=observation,joint_action,reward,episode"], log_b)
    graph = _popen(["-m", "mpr_ros.nodes.launch", "--opponents", "train", "--episodes", str(EPISODES),
                    "--seed", str(SEED), "--record", str(clean), "--min-subscribers", "4", "--no-monitor"],
                   log_graph)
    snapshot, deadline = None, time.monotonic() + 180
    try:
        while graph.poll() is None and time.monotonic() < deadline:
            whole, labels = _whole_episodes(killed)
            if whole >= KILL_AFTER_EPISODES and labels >= 2:  # enough for a fit (two labels at least)
                reader = BagReader(killed)
                snapshot = list(reader.messages())  # what B's flushed chunks hold now
                snapshot_chunks = reader.recovery[0].chunks
                os.kill(rec_b.pid, signal.SIGKILL)
                break
            time.sleep(0.1)
        rc = graph.wait(timeout=max(1, deadline - time.monotonic()))
    finally:
        for p in (rec_b, graph):
            if p.poll() is None:
                p.kill()
                p.wait()
        log_b.close()
        log_graph.close()
    text = (tmp / "graph.log").read_text()
    assert rc == 0, text[-3000:]
    assert snapshot is not None, f"recorder B was not killed while the graph ran:\n{text[-2000:]}"
    assert rec_b.returncode == -signal.SIGKILL
    return clean, killed, snapshot, snapshot_chunks, text


def test_recorded_bag_carries_the_env_spec_and_independent_readers_read_it(recorded):
    """The bridge's latched env_spec reaches the recorder, and rosbags and the mcap library, which know
    nothing of mpr_ros, read it back as the JSON spec of the run (Push, its training opponents)."""
    clean = recorded[0]
    expected = spec_dict(env_spec("push"), ["d=0.1", "d=0.3", "d=0.75", "d=1"])
    with AnyReader([clean], default_typestore=TYPESTORE) as reader:
        (conn,) = [c for c in reader.connections if c.topic == "/mpr/env_spec"]
        assert conn.msgtype == "std_msgs/msg/String" and conn.msgcount == 1
        (raw,) = [raw for _, _, raw in reader.messages(connections=[conn])]
        assert json.loads(reader.deserialize(raw, conn.msgtype).data) == expected
    from mcap.reader import make_reader
    with open(clean / "clean_0.mcap", "rb") as f:
        (channel,) = [c for c in make_reader(f).get_summary().channels.values() if c.topic == "/mpr/env_spec"]
        assert "transient_local" in channel.metadata["offered_qos_profiles"]
    assert read_bag(clean).spec == expected


def test_recorded_bag_has_every_topic_and_rosbags_reads_the_right_values(recorded):
    clean, _, _, _, log = recorded
    assert (clean / "metadata.yaml").is_file() and (clean / "clean_0.mcap").is_file()
    ours = BagReader(clean)
    assert ours.topics and ours.complete, ours.describe()
    with AnyReader([clean], default_typestore=TYPESTORE) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
        returns, rewards = {}, Counter()
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/mpr/reward":
                rewards[int(msg.data[0])] += msg.data[2]
            elif conn.topic == "/mpr/episode" and msg.name == "episode_end":
                values = {kv.key: kv.value for kv in msg.values}
                returns[int(values["episode"])] = float(values["return"])
    expected = {(t if t.startswith("/") else f"/mpr/{t}"): ty for t, ty in TOPIC_TYPES.items()}
    # no trainer in this graph: nothing was published there
    del expected["/mpr/checkpoint"], expected["/mpr/checkpoint_data"]
    assert types == expected
    steps = EPISODES * 25
    assert counts["/mpr/observation"] == counts["/mpr/representation"] == EPISODES * 26
    assert counts["/mpr/nearest_opponent"] == EPISODES * 26
    assert counts["/mpr/action"] == counts["/mpr/joint_action"] == counts["/mpr/reward"] == steps
    assert counts["/mpr/episode"] == 2 * EPISODES
    assert counts["/clock"] >= steps and counts["/diagnostics"] >= 3
    assert counts == {t: i.message_count for t, i in ours.topics.items()}
    # the values: the bag's returns are exactly what the same checkpoint and seed give in process
    learner, _ = load_learner(SHIPPED_CHECKPOINT)
    reference = evaluate_in_process(learner, Simulation("push", "train", SEED), EPISODES)
    assert [returns[e] for e in range(EPISODES)] == reference
    for e in range(EPISODES):
        assert rewards[e] == pytest.approx(returns[e], abs=1e-9)


def test_killed_recorder_loses_no_flushed_chunk_and_its_bag_trains(recorded, tmp_path):
    clean, killed, snapshot, snapshot_chunks, _ = recorded
    reader = BagReader(killed)
    recovered = list(reader.messages())
    (rec,) = reader.recovery
    assert not rec.complete and rec.problem and rec.chunks >= snapshot_chunks >= 1
    # the writer died: no summary, but metadata.yaml as of its last flushed chunk
    assert 0 < read_metadata(killed)["message_count"] <= len(recovered)
    # reindexed, it is a whole bag for rosbags too, holding every message recovered
    repaired, _ = reindex(killed, tmp_path / "reindexed")
    with AnyReader([repaired], default_typestore=TYPESTORE) as rosbags_reader:
        assert sum(1 for _ in rosbags_reader.messages()) == len(recovered)
    # every message of every chunk flushed before the kill is there, in order, bytes unchanged
    assert recovered[:len(snapshot)] == snapshot
    # and per topic the recovered messages are exactly the first ones the clean recorder got
    full = {}
    for m in BagReader(clean).messages(["/mpr/observation", "/mpr/joint_action", "/mpr/reward",
                                        "/mpr/episode"]):
        full.setdefault(m.topic, []).append(m.data)
    got = {}
    for m in recovered:
        got.setdefault(m.topic, []).append(m.data)
    assert set(got) == set(full)
    for topic, data in got.items():
        assert data == full[topic][:len(data)], topic
        assert len(data) < len(full[topic])  # killed mid-run
    out = tmp_path / "phi.safetensors"
    report = fit_from_bags([killed], out, FitConfig(epochs=1), start=SHIPPED_CHECKPOINT, opponents="all",
                           log=lambda line: None)
    (bag,) = report["bags"]
    assert bag["episodes"] >= KILL_AFTER_EPISODES
    assert any("recovered" in w for w in bag["warnings"])
    load_learner(out)


def test_offline_training_from_sample_bags_drives_the_graph(tmp_path):
    """bags/ -> trainer (offline) -> checkpoint -> encoder_node and agent_node -> graph against d = 0.5."""
    out = tmp_path / "phi_offline.safetensors"
    lines = []
    report = fit_from_bags([REPO / "bags"], out, FitConfig(epochs=40, seed=0), start=SHIPPED_CHECKPOINT,
                           log=lines.append)
    assert report["opponents"] == ["d=0.1", "d=0.3", "d=0.75", "d=1"]
    assert sum(report["held_out_nearest"]["d=0.5"].values()) == 10  # bags/push_test, held out
    assert len(report["correlations"]) == 41 and sum(line.startswith("epoch ") for line in lines) == 40
    # the fitted phi ranks the bags' opponent pairs by d2 and names the training defenders above chance (in
    # process, 400 episodes); thresholds from 12 fit seeds, where a frozen fit falls below the correlation's
    # and a zeroed phi below the balanced accuracy's (results/test_distributions/). How often it reads
    # d = 0.5 as d = 0.3 or d = 0.75 varies too much between fits (126-185 of 200) to assert.
    assert report["correlations"][-1] >= threshold("offline_fit", "final_correlation"), report["correlations"]
    torch.set_num_threads(1)  # as the nodes run phi
    learner, meta = load_learner(out)
    stats = push_readout_stats(learner, meta, seed=0)
    assert stats["balanced_accuracy"] >= threshold("offline_fit", "balanced_accuracy"), stats
    episodes = 8
    proc = subprocess.run([sys.executable, "-m", "mpr_ros.nodes.launch", "--checkpoint", str(out),
                           "--opponents", "test", "--episodes", str(episodes), "--seed", "0"], cwd=REPO,
                          env=_env(), capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert f"checkpoint {out} (dqn+mpr-nors)" in proc.stdout  # encoder_node loaded it unchanged
    readouts = re.findall(r"\[monitor\] episode (\d+) vs d=0.5: return (\S+), nearest known opponent (\S+)",
                          proc.stdout)
    assert [int(e) for e, _, _ in readouts] == list(range(episodes))
    # the graph reads and acts exactly as the checkpoint does in process
    _, readings = readings_in_process(learner, meta, Simulation("push", "test", 0), episodes)
    assert [r for _, _, r in readouts] == episode_readouts(readings)
    reference = evaluate_in_process(learner, Simulation("push", "test", 0), episodes)
    assert [float(r) for _, r, _ in readouts] == pytest.approx(reference, abs=5e-4)


def test_trainer_node_trains_from_bags_as_a_node_and_announces(recorded, tmp_path):
    killed = recorded[1]  # a few episodes: a quick fit
    out = tmp_path / "phi.safetensors"
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    try:
        node = Node("test_checkpoint_listener", namespace="/mpr", context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        announced = []
        node.create_subscription(String, "checkpoint",
                                 lambda m: announced.append(parse_checkpoint_announcement(m)), LATCHED_QOS)
        proc = _popen(["-m", "mpr_ros.nodes.trainer_node", "--ros-args", "-r", "__ns:=/mpr",
                       "-p", f"bags:={killed}", "-p", f"output:={out}", "-p", "opponents:=all",
                       "-p", "epochs:=1", "-p", f"checkpoint:={SHIPPED_CHECKPOINT}"], subprocess.PIPE)
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for _ in range(20):
            executor.spin_once(timeout_sec=0.05)
        log = proc.communicate(timeout=10)[0].decode()
    finally:
        rclpy.try_shutdown(context=ctx)
    assert proc.returncode == 0, log[-2000:]
    written = tmp_path / "phi_1.safetensors"
    assert written.is_file() and (tmp_path / "phi_1.json").is_file()
    assert announced == [CheckpointAnnouncement(str(written), file_sha256(written))], log[-2000:]
    assert "epoch 1/1: loss" in log
