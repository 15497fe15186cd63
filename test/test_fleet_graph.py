"""A fleet on DDS: bridges in their own namespaces feed one trainer and one recorder; checkpoints reach a
robot that does not share the trainer's disk, and only when their SHA-256 is the announced one.

Each bridge runs its own lockstep (encoder_node, agent_node) in its namespace (mpr_graph --fleet 2); the
trainer and the recorder take every namespace (``namespaces``). The recorder's bag is read back with the
mcap library's reader and rclpy's deserialization, nothing of msg_bridge.bag, and then with the offline
trainer's reader.
"""
import hashlib
import re
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import rclpy
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray, String, UInt8MultiArray

from conftest import gone, graph_env, spin_for, spin_until, start_node, started_pids, stop_all
from msg_bridge.bag import read_bag
from msg_bridge.contract import (checkpoint_announcement, checkpoint_data, parse_counters,
                                 parse_episode_event, unpack_step)
from msg_bridge.qos import DIAGNOSTICS_QOS, EVENT_QOS, LATCHED_QOS, STEP_QOS
from mpr_ros.checkpoint import load_checkpoint, save_checkpoint
from mpr_ros.policy import SHIPPED_CHECKPOINT, load_learner

DOMAIN = 230  # this module's own (the other graph tests use 1..221)
FLEET = ("/fleet/robot1", "/fleet/robot2")
EPISODES = 10
T = 25  # Push's episode length


class Probe:
    """In-process node of the test: diagnostics, observations and representations of one namespace."""

    def __init__(self, ns):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN)
        self.node = Node("fleet_probe", namespace=ns, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.diag, self.obs, self.reps = {}, {}, {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, DIAGNOSTICS_QOS)
        self.node.create_subscription(Float64MultiArray, "observation", self._on_step(self.obs), STEP_QOS)
        self.node.create_subscription(Float64MultiArray, "representation", self._on_step(self.reps), STEP_QOS)

    def watch(self, ns):
        """({(e, t): values} of observation, of representation) on the absolute topics of ``ns``."""
        obs, reps = {}, {}
        self.node.create_subscription(Float64MultiArray, f"{ns}/observation", self._on_step(obs), STEP_QOS)
        self.node.create_subscription(Float64MultiArray, f"{ns}/representation", self._on_step(reps),
                                      STEP_QOS)
        return obs, reps

    def _on_diag(self, msg):
        for status in msg.status:
            self.diag[status.name] = parse_counters(status)

    @staticmethod
    def _on_step(store):
        def on(msg):
            s = unpack_step(msg)
            store[s.key] = s.values
        return on

    def spin_until(self, cond, timeout, what):
        spin_until(self.executor, cond, timeout, what)

    def spin_for(self, seconds):
        spin_for(self.executor, seconds)

    def close(self):
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def lockstep(ns, seed, episodes, log, encoder=True, bridge=()):
    """encoder_node (unless ``encoder`` is False), agent_node and simulator_bridge (more parameters:
    ``bridge``) of one robot in ``ns`` (shipped checkpoint)."""
    return robot_nodes(ns, log, encoder) + [robot_bridge(ns, seed, episodes, log, bridge)]


def robot_nodes(ns, log, encoder=True):
    """encoder_node (unless ``encoder`` is False) and agent_node of one robot in ``ns``."""
    procs = [start_node("encoder_node", ns, [], DOMAIN, log)] if encoder else []
    return procs + [start_node("agent_node", ns, [], DOMAIN, log)]


def robot_bridge(ns, seed, episodes, log, bridge=()):
    return start_node("simulator_bridge", ns, ["-p", "opponents:=train", "-p", f"seed:={seed}", "-p",
                                               f"episodes:={episodes}", *bridge], DOMAIN, log)


def mcap_messages(bag: Path):
    """(topic, rclpy message) of every message in the bag, by the mcap library's reader."""
    from mcap.reader import make_reader
    types = {"std_msgs/msg/Float64MultiArray": Float64MultiArray,
             "diagnostic_msgs/msg/DiagnosticStatus": DiagnosticStatus}
    for path in sorted(bag.glob("*.mcap")):
        with open(path, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages():
                if schema.name in types:
                    yield channel.topic, deserialize_message(message.data, types[schema.name])


def test_two_bridges_in_two_namespaces_feed_one_trainer_and_one_recorder(tmp_path):
    """mpr_graph --fleet 2: two robots' lockstep graphs, one trainer and one recorder over both."""
    out = tmp_path / "train" / "phi.safetensors"
    bag = tmp_path / "fleet_bag"
    proc = subprocess.run(
        [sys.executable, "-m", "mpr_ros.nodes.launch", "--fleet", "2", "--ns", "/fleet", "--opponents",
         # a refit after 16 of the 2 x 10 episodes holds at least 6 of each robot's, however far apart
         # the two robots run
         "train", "--episodes", str(EPISODES), "--train", "--refit-every", "16", "--epochs", "1",
         "--train-output", str(out), "--record", str(bag),
         "--record-topics", "observation,joint_action,episode",
         "--stop-timeout", "60"],  # a refit running when the bridges finish completes its write
        cwd=tmp_path, env=graph_env(DOMAIN), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        timeout=300)
    text = proc.stdout
    assert proc.returncode == 0, text[-4000:]
    assert all(gone(pid) for pid in started_pids(text).values())
    assert set(started_pids(text)) == {f"{n}_robot{i}" for n in ("encoder_node", "agent_node",
                                                                 "simulator_bridge") for i in (1, 2)} \
        | {"trainer_node", "recorder"}
    assert all(f"[monitor {ns}] episode " in text for ns in FLEET)  # a monitor per robot
    written = [p for p in sorted(out.parent.glob("phi_*.safetensors"))
               if load_checkpoint(p)[1].get("sources") == list(FLEET)]
    assert written, text[-4000:]
    assert set(load_checkpoint(written[0])[1]["opponents"]) <= {"d=0.1", "d=0.3", "d=0.75", "d=1"}

    # the bag by the mcap library: each source's steps under its own names, every episode complete
    obs, joint, events = defaultdict(set), defaultdict(set), defaultdict(list)
    for topic, msg in mcap_messages(bag):
        ns, role = topic.rsplit("/", 1)
        if role == "episode":
            events[ns].append(parse_episode_event(msg))
        else:
            s = unpack_step(msg)
            (obs if role == "observation" else joint)[ns].add(s.key)
    assert set(obs) == set(joint) == set(events) == set(FLEET)
    for ns in FLEET:
        ends = [e for e in events[ns] if e["kind"] == "episode_end"]
        assert sorted(e["episode"] for e in ends) == list(range(EPISODES))
        assert {e["source"] for e in events[ns]} == {ns} and {e["status"] for e in ends} == {"complete"}
        assert obs[ns] == {(e, t) for e in range(EPISODES) for t in range(T + 1)}
        assert joint[ns] == {(e, t) for e in range(EPISODES) for t in range(T)}

    # the offline trainer's reader: per (source, episode), both namespaces of the one bag
    found = read_bag(bag)
    assert found.namespaces == FLEET and found.sources == {ns: ns for ns in FLEET}
    assert sorted((e.source, e.episode_id) for e in found.episodes) == [
        (ns, e) for ns in FLEET for e in range(EPISODES)]
    assert found.counters.get("rejected", 0) == 0 and found.counters["episodes_incomplete"] == 0


def phi_outputs(learner, obs_seq):
    with torch.no_grad():
        z, _ = learner.phi(torch.as_tensor(np.asarray(obs_seq, np.float32))[None])
    return z[0].numpy()


def test_a_robot_away_from_the_trainers_disk_loads_the_bytes_and_refuses_a_forged_announcement(tmp_path):
    """The announced path does not exist where the encoder runs: it loads the bytes of the announced hash
    and encodes with the new phi. A forged announcement (a file here of another hash, or no bytes of that
    hash) and forged bytes (not of the hash they state) are refused, and it keeps encoding with the phi it
    has."""
    tensors, metadata = load_checkpoint(SHIPPED_CHECKPOINT)
    g = torch.Generator().manual_seed(0)
    new = {k: v + 0.05 * torch.randn(v.shape, generator=g) if k.startswith("phi.") else v
           for k, v in tensors.items()}
    remote = tmp_path / "trainer_disk" / "phi_1.safetensors"
    save_checkpoint(remote, new, metadata)
    data = remote.read_bytes()
    remote.unlink()  # the trainer's disk is elsewhere
    digest = hashlib.sha256(data).hexdigest()
    new_learner, _ = load_learner(remote, "push", data)
    ns, enc = "/fleet_remote", "/fleet_remote/encoder_node"
    log_path = tmp_path / "remote.log"
    with open(log_path, "w") as log:
        procs = lockstep(ns, 3, 0, log)
        probe = Probe(ns)
        try:
            probe.spin_until(lambda: probe.diag.get(enc, {}).get("observations_processed", 0) > 0, 120,
                             "the lockstep")
            data_pub = probe.node.create_publisher(UInt8MultiArray, "checkpoint_data", LATCHED_QOS)
            ann_pub = probe.node.create_publisher(String, "checkpoint", LATCHED_QOS)
            probe.spin_until(lambda: ann_pub.get_subscription_count() >= 2
                             and data_pub.get_subscription_count() >= 2, 30, "checkpoint subscribers")
            msg, _ = checkpoint_data(data)
            data_pub.publish(msg)
            ann_pub.publish(checkpoint_announcement(str(remote), digest))
            probe.spin_until(lambda: probe.diag.get(enc, {}).get("checkpoint_sha256") == digest, 30,
                             "the switch to the announced bytes")
            switched = dict(probe.diag[enc])
            assert switched["checkpoints_from_bytes"] == 1 and switched["checkpoint"] == str(remote)

            # forged: a file here under another hash; a hash whose bytes never come; bytes not of their hash
            ann_pub.publish(checkpoint_announcement(str(SHIPPED_CHECKPOINT), "0" * 64))
            probe.spin_until(lambda: probe.diag[enc].get("rejected_checkpoint_hash", 0) >= 2, 30,
                             "the refusal of a forged announcement")
            forged, _ = checkpoint_data(data[:-8] + bytes(8))
            forged.layout.dim[0].label = digest
            data_pub.publish(forged)
            probe.spin_until(lambda: probe.diag[enc].get("rejected_checkpoint_hash", 0) >= 3, 30,
                             "the refusal of forged bytes")
            processed = probe.diag[enc]["observations_processed"]
            probe.spin_until(lambda: probe.diag[enc]["observations_processed"] > processed + 3 * (T + 1), 60,
                             "more episodes after the forgeries")
            after = dict(probe.diag[enc])
        finally:
            probe.close()
            stop_all(procs)
    text = log_path.read_text()
    assert after["checkpoint_sha256"] == digest and after["checkpoint_loads"] == 1, text[-3000:]
    assert after["rejected_checkpoint_hash"] == 3 and after.get("rejected_checkpoint", 0) == 0
    # the episodes encoded after the switch are the new phi's outputs, before and after the forgeries
    episodes = sorted({e for e, t in probe.reps if t == 0})
    whole = [e for e in episodes if all((e, t) in probe.reps and (e, t) in probe.obs for t in range(T + 1))]
    uses_new = [np.allclose(phi_outputs(new_learner, [probe.obs[(e, t)] for t in range(T + 1)]),
                            np.stack([probe.reps[(e, t)] for t in range(T + 1)]), atol=1e-5) for e in whole]
    assert uses_new and uses_new[-1] and uses_new[-3:] == [True] * 3, (whole, uses_new)
    assert "now encoding with " + str(remote) in text


def test_one_encoder_serving_two_robots_gives_each_the_representations_of_its_own_encoder(tmp_path):
    """One encoder_node with namespaces:=[robot1, robot2] beside each robot's agent and bridge, against
    the same two robots (same seeds, same checkpoint) with an encoder each: every robot's agent receives
    the same representations, bit for bit, so it plays the same episodes."""
    seeds = {"robot1": 5, "robot2": 6}
    shared = [f"/fleet_shared/{r}" for r in seeds]
    own = [f"/fleet_own/{r}" for r in seeds]
    episodes = 4
    probe = Probe("/fleet_shared")
    seen = {ns: probe.watch(ns) for ns in shared + own}
    # the probe's observation subscription is the third the bridge waits for, so it misses no step; and the
    # bridges start once the probe has matched every encoder's representations (discovery can take seconds)
    bridge = ["-p", "min_subscribers:=3", "-p", "min_episode_subscribers:=2"]
    log_path = tmp_path / "encoders.log"
    with open(log_path, "w") as log:
        procs = [start_node("encoder_node", "/fleet_shared",
                            ["-p", f"namespaces:=[{','.join(shared)}]"], DOMAIN, log)]
        for ns_shared, ns_own in zip(shared, own):
            procs += robot_nodes(ns_shared, log, encoder=False) + robot_nodes(ns_own, log)
        try:
            probe.spin_until(lambda: all(probe.node.count_publishers(f"{ns}/representation") >= 1
                                         for ns in shared + own), 120, "every robot's encoder")
            bridges = [robot_bridge(ns, seed, episodes, log, bridge)
                       for ns_shared, ns_own, seed in zip(shared, own, seeds.values())
                       for ns in (ns_shared, ns_own)]
            procs += bridges
            want = {(e, t) for e in range(episodes) for t in range(T + 1)}
            try:
                probe.spin_until(lambda: all(set(reps) >= want for _, reps in seen.values())
                                 and all(p.poll() is not None for p in bridges), 240,
                                 "every robot's episodes and the bridges' exit")
            except AssertionError as err:  # which robot stalled where, and what the nodes said
                got = {ns: (len(set(obs) & want), len(set(reps) & want))
                       for ns, (obs, reps) in seen.items()}
                said = [line for line in log_path.read_text().splitlines()
                        if "WARN" in line or "ERROR" in line]
                raise AssertionError(f"{err}: (observations, representations) of {len(want)} per robot "
                                     f"{got}, bridges' exit codes {[p.poll() for p in bridges]}; the nodes' "
                                     f"warnings and errors: {said[-30:]}") from None
            probe.spin_until(lambda: probe.diag.get("/fleet_shared/encoder_node"), 5, "the diagnostics")
            diag = dict(probe.diag["/fleet_shared/encoder_node"])
        finally:
            probe.close()
            stop_all(procs)
    text = log_path.read_text()
    assert all(p.returncode == 0 for p in bridges), text[-3000:]
    assert diag["observations_processed"] == 2 * episodes * (T + 1) and diag["rejected"] == 0, diag
    assert {diag[f"episode{ns}"] for ns in shared} == {episodes - 1}
    for ns_shared, ns_own in zip(shared, own):
        (obs_a, reps_a), (obs_b, reps_b) = seen[ns_shared], seen[ns_own]
        assert set(reps_a) == set(reps_b) == set(obs_a) == set(obs_b) == want
        assert all(np.array_equal(reps_a[k], reps_b[k]) and np.array_equal(obs_a[k], obs_b[k]) for k in want)
    # the two robots played different episodes, so the shared encoder kept their states apart
    (_, reps_1), (_, reps_2) = seen[shared[0]], seen[shared[1]]
    assert any(not np.array_equal(reps_1[k], reps_2[k]) for k in want)


def test_a_bridge_killed_mid_episode_and_started_again_costs_only_that_episode(tmp_path):
    """Two robots into one trainer; robot2's bridge is SIGKILLed in the middle of an episode and started
    again: robot1 goes on, the trainer drops the episode robot2 was killed in and counts it
    (episodes_abandoned), and assembles every complete episode either bridge reported in its episode_end
    events, robot2's new run included (its encoder and agent follow the new run: bridge_restarts)."""
    robots = ("/fleet_kill/robot1", "/fleet_kill/robot2")
    episodes = {robots[0]: 16, robots[1]: 6}
    probe = Probe("/fleet_kill")
    starts, ends = defaultdict(list), defaultdict(list)

    def on_event(ns):
        def on(msg):
            ev = parse_episode_event(msg)
            (starts if ev["kind"] == "episode_start" else ends)[ns].append(ev)
        return on
    for ns in robots:
        probe.node.create_subscription(DiagnosticStatus, f"{ns}/episode", on_event(ns), EVENT_QOS)
    victim_obs, _ = probe.watch(robots[1])
    # encoder, agent and trainer on observation; and the probe on episode
    bridge = ["-p", "min_subscribers:=3", "-p", "min_episode_subscribers:=4"]
    trainer_name = "/fleet_kill/trainer_node"
    log_path = tmp_path / "kill.log"
    with open(log_path, "w") as log:
        procs = [start_node("trainer_node", "/fleet_kill",
                            ["-p", f"namespaces:=[{','.join(robots)}]", "-p", "refit_every:=1000", "-p",
                             f"output:={tmp_path / 'phi.safetensors'}", "-p",
                             f"checkpoint:={SHIPPED_CHECKPOINT}"], DOMAIN, log)]
        for i, ns in enumerate(robots):
            procs += lockstep(ns, 20 + i, episodes[ns], log, bridge=bridge)
        survivor, victim = procs[3], procs[-1]
        try:
            # a few steps into its third episode: every node has had that episode's start
            probe.spin_until(lambda: len(ends[robots[1]]) >= 2 and (len(ends[robots[1]]), 3) in victim_obs,
                             180, "robot2 in its third episode")
            victim.kill()
            victim.wait()
            probe.spin_for(2.0)  # what the killed bridge had sent arrives
            first_run = ({e["episode"] for e in starts[robots[1]]},
                         [e for e in ends[robots[1]] if e["status"] == "complete"])
            procs.append(start_node("simulator_bridge", robots[1],
                                    ["-p", "opponents:=train", "-p", "seed:=21", "-p",
                                     f"episodes:={episodes[robots[1]]}", *bridge], DOMAIN, log))
            again = procs[-1]
            probe.spin_until(lambda: again.poll() is not None and survivor.poll() is not None, 240,
                             "both bridges' last episodes")
            want = {ns: len([e for e in ends[ns] if e["status"] == "complete"]) for ns in robots}
            probe.spin_until(lambda: all(probe.diag.get(trainer_name, {}).get(f"episodes_from{ns}", 0)
                                         >= want[ns] for ns in robots), 30, "the trainer's episodes")
            probe.spin_for(1.5)  # the diagnostics after the last episode
            diag = dict(probe.diag[trainer_name])
        finally:
            probe.close()
            stop_all(procs)
    text = log_path.read_text()
    assert again.returncode == 0 and survivor.returncode == 0, text[-3000:]
    # the first run: killed in an episode it had started, after the complete ones
    assert len(first_run[0]) == len(first_run[1]) + 1 >= 3
    assert len(ends[robots[0]]) == episodes[robots[0]] and len(want) == 2
    assert want[robots[1]] == len(first_run[1]) + episodes[robots[1]]
    assert {e["status"] for ns in robots for e in ends[ns]} == {"complete"}
    assert all(diag[f"episodes_from{ns}"] == want[ns] for ns in robots), diag
    assert diag["episodes_abandoned"] == 1 and diag["source_restarts"] == 1, diag
    assert diag.get("episodes_incomplete", 0) == 0, diag
    assert "the bridge started again" in text


def test_episodes_that_end_during_a_refit_get_their_refit_after_the_robot_stops(tmp_path):
    """refit_every 6 of 12 episodes: the first fit (30 epochs, seconds) is still running when the robot's
    last 6 episodes end (a fraction of a second), and no episode comes after them; the trainer still fits
    them once the first fit is done, as the second checkpoint, which holds all 12."""
    ns = "/fleet_tail/robot1"
    out = tmp_path / "train" / "phi.safetensors"
    bridge = ["-p", "min_subscribers:=3"]  # encoder, agent and trainer on observation
    log_path = tmp_path / "tail.log"
    with open(log_path, "w") as log:
        procs = [start_node("trainer_node", ns, ["-p", "refit_every:=6", "-p", "epochs:=30", "-p",
                                                 f"output:={out}", "-p", f"checkpoint:={SHIPPED_CHECKPOINT}"],
                            DOMAIN, log)]
        procs += lockstep(ns, 31, 12, log, bridge=bridge)
        try:
            procs[-1].wait(timeout=180)
            second = out.parent / "phi_2.safetensors"
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not second.exists():
                time.sleep(0.5)
        finally:
            stop_all(procs)
    text = log_path.read_text()
    assert procs[-1].returncode == 0, text[-3000:]
    first_log = re.search(r"refit 1: (\d+) episodes", text)
    assert first_log and int(first_log.group(1)) < 12, text[-3000:]  # the tail really ended during fit 1
    assert second.exists(), text[-3000:]
    assert re.search(r"refit 2: 12 episodes", text), text[-3000:]
