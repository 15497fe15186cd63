"""Online training in the graph: trainer_node refits phi, encoder_node switches to it, nothing lost.

The launcher runs bridge, encoder, agent and trainer against the training opponents; a probe in
this process records every observation and representation. Checks: the trainer wrote new checkpoints
whose phi differs from the start's; the encoder switched to them (its log, and the representations
themselves: episodes after the
switch are exactly the new phi's outputs on their observations, not the old phi's); and every observation
of an ended episode got exactly one representation (same (episode, step) keys, none doubled).
"""
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch
from conftest import REPO, gone, graph_env, started_pids


DOMAIN = 73
NS = "/t_train"


class Probe:
    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import Float64MultiArray, String

        from msg_bridge.contract import EPISODE_END, parse_episode_event, unpack_step
        from msg_bridge.qos import EVENT_QOS, LATCHED_QOS, STEP_QOS

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(args=["--ros-args", "-r", f"__ns:={NS}"], context=self.context, domain_id=DOMAIN)
        self.node = rclpy.create_node("probe", context=self.context)
        self.obs, self.reps = {}, {}
        self.dup_reps = 0
        self.ended = []  # episode ids, in the order their episode_end arrived
        self.ended_at_first_checkpoint = None

        def on_obs(msg):
            s = unpack_step(msg)
            self.obs[s.key] = s.values

        def on_rep(msg):
            s = unpack_step(msg)
            self.dup_reps += s.key in self.reps
            self.reps[s.key] = s.values

        def on_episode(msg):
            event = parse_episode_event(msg)
            if event["kind"] == EPISODE_END:
                self.ended.append(event["episode"])

        def on_checkpoint(msg):
            if self.ended_at_first_checkpoint is None:
                self.ended_at_first_checkpoint = len(self.ended)
        self.node.create_subscription(DiagnosticStatus, "episode", on_episode, EVENT_QOS)
        self.node.create_subscription(String, "checkpoint", on_checkpoint, LATCHED_QOS)
        self.rep_sub = self.node.create_subscription(Float64MultiArray, "representation", on_rep, STEP_QOS)
        # observations only once the encoder's representation publisher is matched, so every episode the
        # probe sees whole has its representations seen whole too (a late match misses the first ones)
        self.subscribe_obs = lambda: self.node.create_subscription(Float64MultiArray, "observation", on_obs,
                                                                   STEP_QOS)
        self.obs_sub = None
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.running = True
        self.thread = threading.Thread(target=self.spin, daemon=True)
        self.thread.start()

    def spin(self):
        while self.running:
            if self.obs_sub is None and self.rep_sub.get_publisher_count() >= 1:
                self.obs_sub = self.subscribe_obs()
            self.executor.spin_once(timeout_sec=0.1)

    def close(self):
        time.sleep(1.0)
        self.running = False
        self.thread.join()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def phi_outputs(path, obs_seq):
    from mpr_ros.policy import load_learner
    learner, _ = load_learner(path, "push")
    with torch.no_grad():
        z, _ = learner.phi(torch.as_tensor(np.asarray(obs_seq, np.float32))[None])
    return z[0].numpy()


def test_online_training_switches_phi_without_losing_an_observation(tmp_path):
    os.environ["ROS_DOMAIN_ID"] = str(DOMAIN)
    probe = Probe()
    try:
        out_path = tmp_path / "train" / "phi.safetensors"
        # episodes without end, stopped with Ctrl-C once three episodes have ended after the first refit:
        # how many episodes a refit takes depends on the machine, what is checked does not
        proc = subprocess.Popen(
            [sys.executable, "-m", "mpr_ros.nodes.launch", "--opponents", "train", "--episodes", "0", "--ns",
             NS, "--train", "--refit-every", "16", "--epochs", "2", "--train-output", str(out_path),
             "--min-subscribers", "4"],
            cwd=tmp_path, env=graph_env(DOMAIN), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True)
        output = []
        reader = threading.Thread(target=lambda: output.extend(proc.stdout), daemon=True)
        reader.start()
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None and (
                probe.ended_at_first_checkpoint is None
                or len(probe.ended) < probe.ended_at_first_checkpoint + 3):
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        reader.join(timeout=10)
    finally:
        probe.close()
    out = "".join(output)
    assert probe.ended_at_first_checkpoint is not None, f"no checkpoint announced within 300 s:\n{out}"
    assert proc.returncode == 0, out
    assert all(gone(pid) for pid in started_pids(out).values())

    written = sorted(out_path.parent.glob("phi_*.safetensors"))
    assert len(written) >= 1, out
    start = REPO / "mpr_ros" / "data" / "push_mpr_nors.safetensors"
    from mpr_ros.checkpoint import load_checkpoint
    t0, _ = load_checkpoint(start)
    t1, meta1 = load_checkpoint(written[0])
    assert any(not torch.equal(t0[k], t1[k]) for k in t0 if k.startswith("phi."))
    assert all(torch.equal(t0[k], t1[k]) for k in t0 if k.startswith("q."))
    # the labels of the buffered episodes (the first refit may not have seen all four yet)
    assert 2 <= len(meta1["opponents"]) and set(meta1["opponents"]) <= {"d=0.1", "d=0.3", "d=0.75", "d=1"}
    assert "fit" in meta1
    switched = re.findall(r"\[encoder_node\].*now encoding with (\S+)", out)
    assert switched and all(Path(p) in written for p in switched), out

    # nothing lost or doubled between the old and the new checkpoint: from the first episode the probe saw
    # whole (its representation subscription matches the encoder's publisher when discovery gets there,
    # well before the first refit at episode 16), every ended episode has its 26 observations and exactly
    # one representation of each.
    last = max(probe.ended)
    assert sorted(probe.ended) == list(range(last + 1))
    first = min(e for e in range(1, last + 1) if all((e, t) in probe.reps for t in range(26)))
    complete = {(e, t) for e in range(first, last + 1) for t in range(26)}
    assert complete <= set(probe.obs)
    assert {k for k in probe.reps if first <= k[0] <= last} == complete and probe.dup_reps == 0
    # the step in flight at Ctrl-C is left out: a reliable sample the dying bridge sent may reach the encoder
    # and not the probe, so its representation can arrive without its observation
    assert {k for k in probe.reps if k[0] <= last} <= set(probe.obs)

    # each episode was encoded by one phi; the last ones by a refitted phi, not the start's
    candidates = [start] + written
    matched = []
    for e in range(first, last + 1):
        obs_seq = [probe.obs[(e, t)] for t in range(26)]
        reps = np.stack([probe.reps[(e, t)] for t in range(26)])
        hits = [c for c in candidates if np.allclose(phi_outputs(c, obs_seq), reps, atol=1e-5)]
        assert len(hits) == 1, f"episode {e} matches {hits}"
        matched.append(hits[0])
    assert matched[0] == start and matched[-1] != start, matched
    assert matched == sorted(matched, key=candidates.index)  # switches only forward, at episode starts
