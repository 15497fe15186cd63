"""A trainer killed mid-write never leaves a file a reader loads half, a restarted trainer goes on from its
newest checkpoint, and encoder_node loads announced files only from its checkpoint_dir.

Real processes: the checkpoint writer the trainer uses (checkpoint.save_checkpoint) is SIGKILLed 100 times
while a reader process polls the path it writes; trainer_node and encoder_node run as nodes on ROS_DOMAIN_ID
124..125 (this module's own), checked by what arrives on the topics.
"""
import hashlib
import json
import struct
import subprocess
import sys

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String, UInt8MultiArray

from conftest import REPO, graph_env, spin_until, start_node, stop_all
from msg_bridge.contract import (checkpoint_announcement, checkpoint_data, parse_checkpoint_announcement,
                                 parse_counters)
from msg_bridge.qos import DIAGNOSTICS_QOS, LATCHED_QOS
from mpr_ros.checkpoint import file_sha256, load_checkpoint, save_checkpoint
from mpr_ros.policy import SHIPPED_CHECKPOINT
from diagnostic_msgs.msg import DiagnosticArray

DOMAIN = 124  # 124..125: this module's own (test_supervision 120..123)
KILLS = 100

# Forks writers of the trainer's checkpoint writer, each rewriting one path in a loop, and SIGKILLs each
# after a random moment; prints how many kills left a temporary file (a kill inside a write).
KILLER = r"""
import json, os, random, signal, sys, time
import torch
torch.set_num_threads(1)
from mpr_ros.checkpoint import load_checkpoint, save_checkpoint
path, kills = sys.argv[1], int(sys.argv[2])
tensors, metadata = load_checkpoint(sys.argv[3])
rng = random.Random(0)
mid_write = 0
for i in range(kills):
    pid = os.fork()
    if pid == 0:
        while True:
            save_checkpoint(path, tensors, metadata)
    time.sleep(rng.uniform(0.002, 0.05))
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    left = [p for p in os.listdir(os.path.dirname(path)) if p.endswith(".tmp")]
    mid_write += bool(left)
    for p in left:
        os.unlink(os.path.join(os.path.dirname(path), p))
print(json.dumps({"kills": kills, "mid_write": mid_write}))
"""

# Polls the path until the stop file appears: each read is whole (a valid checkpoint whose tensor bytes are
# the reference's; the header's key order may differ between processes) or not.
READER = r"""
import hashlib, json, os, struct, sys
from mpr_ros.checkpoint import CheckpointError, load_checkpoint_bytes
path, stop, want = sys.argv[1], sys.argv[2], sys.argv[3]
reads = whole = partial = missing = 0
while not os.path.exists(stop):
    try:
        with open(path, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        missing += 1
        continue
    reads += 1
    try:
        load_checkpoint_bytes(data, path)
        ok = hashlib.sha256(data[8 + struct.unpack_from("<Q", data)[0]:]).hexdigest() == want
    except CheckpointError:
        ok = False
    whole += ok
    partial += not ok
print(json.dumps({"reads": reads, "whole": whole, "partial": partial, "missing": missing}))
"""


def tensor_bytes_sha256(path) -> str:
    """SHA-256 of a safetensors file's tensor bytes (what follows its JSON header)."""
    data = path.read_bytes()
    return hashlib.sha256(data[8 + struct.unpack_from("<Q", data)[0]:]).hexdigest()


def test_a_writer_killed_mid_write_100_times_never_leaves_a_partial_file(tmp_path, reliability):
    path = tmp_path / "phi.safetensors"
    tensors, metadata = load_checkpoint(SHIPPED_CHECKPOINT)
    reference = tmp_path / "reference" / "phi.safetensors"
    save_checkpoint(reference, tensors, metadata)  # the bytes every complete write has
    save_checkpoint(path, tensors, metadata)  # the trainer's last checkpoint, which each kill may replace
    stop = tmp_path / "stop"
    env = graph_env(DOMAIN)
    reader = subprocess.Popen([sys.executable, "-c", READER, str(path), str(stop),
                               tensor_bytes_sha256(reference)], cwd=REPO, env=env, stdout=subprocess.PIPE,
                              text=True)
    try:
        killer = subprocess.run([sys.executable, "-c", KILLER, str(path), str(KILLS), str(reference)],
                                cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
        assert killer.returncode == 0, killer.stderr
    finally:
        stop.touch()
        out, _ = reader.communicate(timeout=60)
    killed, read = json.loads(killer.stdout), json.loads(out)
    print(f"{KILLS} SIGKILLs of the checkpoint writer, {killed['mid_write']} inside a write; reader: {read}")
    assert read["partial"] == 0, read
    assert read["whole"] == read["reads"] > 0 and read["missing"] == 0, read
    assert killed["mid_write"] >= KILLS // 2, killed  # the kills did land inside writes
    load_checkpoint(path)  # what the kills left is the last whole write
    assert tensor_bytes_sha256(path) == tensor_bytes_sha256(reference)
    assert not [p for p in tmp_path.iterdir() if p.suffix == ".tmp"]
    reliability("the checkpoint writer SIGKILLed", KILLS, KILLS - read["partial"],
                f"{killed['mid_write']} of the kills inside a write; a reader loading meanwhile "
                f"({read['reads']} loads) never got a partial file")


class Probe:
    """A listener node in this process: latched checkpoint announcements and every node's counters."""

    def __init__(self, ns: str, domain: int):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node("probe", namespace=ns, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.announced, self.diag = [], {}
        self.node.create_subscription(String, "checkpoint",
                                      lambda m: self.announced.append(parse_checkpoint_announcement(m)),
                                      LATCHED_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.on_diag, DIAGNOSTICS_QOS)

    def on_diag(self, msg):
        for status in msg.status:
            self.diag[status.name] = parse_counters(status)

    def spin_until(self, cond, timeout, what):
        spin_until(self.executor, cond, timeout, what)

    def close(self):
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def test_a_restarted_trainer_announces_its_newest_checkpoint_and_clears_an_unfinished_write(tmp_path):
    out = tmp_path / "train" / "phi.safetensors"
    tensors, metadata = load_checkpoint(SHIPPED_CHECKPOINT)
    save_checkpoint(out.with_name("phi_1.safetensors"), tensors, metadata)
    save_checkpoint(out.with_name("phi_2.safetensors"), tensors, {**metadata, "note": "the newest"})
    stale = out.with_name(".phi_3.safetensors.k1ll3d.tmp")
    stale.write_bytes(SHIPPED_CHECKPOINT.read_bytes()[:4096])
    ns = "/t_resume"
    probe = Probe(ns, DOMAIN)
    with open(tmp_path / "trainer.log", "w") as log:
        proc = start_node("trainer_node", ns, ["-p", f"checkpoint:={SHIPPED_CHECKPOINT}",
                                               "-p", f"output:={out}", "-p", "resume:=true"], DOMAIN, log)
        try:
            probe.spin_until(lambda: probe.announced, 120, "the resumed trainer's announcement")
        finally:
            stop_all([proc])
            probe.close()
    text = (tmp_path / "trainer.log").read_text()
    newest = out.with_name("phi_2.safetensors")
    assert probe.announced[-1].path == str(newest), text
    assert probe.announced[-1].sha256 == file_sha256(newest)
    assert not stale.exists() and f"resuming from {newest}" in text
    assert f"output {out.with_name('phi_3.safetensors')}" in text  # the next version is new


def test_encoder_loads_announced_files_only_from_its_checkpoint_dir(tmp_path):
    allowed, outside = tmp_path / "allowed", tmp_path / "outside"
    tensors, metadata = load_checkpoint(SHIPPED_CHECKPOINT)
    good = allowed / "phi_1.safetensors"
    save_checkpoint(good, tensors, {**metadata, "note": "trusted"})
    evil = outside / "phi_1.safetensors"
    save_checkpoint(evil, tensors, {**metadata, "note": "planted"})
    (allowed / "link.safetensors").symlink_to(evil)
    refused_dir = [str(evil), str(allowed / "link.safetensors"), f"{allowed}/../outside/phi_1.safetensors",
                   "/dev/zero", "/etc/passwd"]  # a relative path: the contract refuses it (test_contract)
    ns, name = "/t_trust", "/t_trust/encoder_node"
    probe = Probe(ns, DOMAIN + 1)
    with open(tmp_path / "encoder.log", "w") as log:
        proc = start_node("encoder_node", ns, ["-p", f"checkpoint_dir:={allowed}",
                                               "-p", "checkpoint_bytes:=false"], DOMAIN + 1, log)
        try:
            ann = probe.node.create_publisher(String, "checkpoint", LATCHED_QOS)
            data_pub = probe.node.create_publisher(UInt8MultiArray, "checkpoint_data", LATCHED_QOS)
            probe.spin_until(lambda: ann.get_subscription_count() >= 1
                             and data_pub.get_subscription_count() >= 1 and name in probe.diag, 120,
                             "encoder_node")

            def counters():
                return probe.diag[name]
            for i, path in enumerate(refused_dir, 1):
                sha = file_sha256(evil) if path != "/dev/zero" else hashlib.sha256(b"").hexdigest()
                ann.publish(checkpoint_announcement(path, sha))
                probe.spin_until(lambda: counters().get("rejected_checkpoint_dir", 0) >= i, 30,
                                 f"refusal of {path}")
            # bytes of a checkpoint that is no file here: refused on a node that takes files only
            msg, digest = checkpoint_data(evil.read_bytes())
            data_pub.publish(msg)
            ann.publish(checkpoint_announcement(str(allowed / "phi_9.safetensors"), digest))
            probe.spin_until(lambda: counters().get("rejected_checkpoint_bytes", 0) >= 1, 30,
                             "refusal of bytes")
            ann.publish(checkpoint_announcement(str(good), file_sha256(good)))
            probe.spin_until(lambda: counters().get("checkpoint") == str(good), 30,
                             "loading the trusted file")
            final = dict(counters())
        finally:
            stop_all([proc])
            probe.close()
    log_text = (tmp_path / "encoder.log").read_text()
    assert final["rejected_checkpoint_dir"] == len(refused_dir), final
    assert final["rejected_checkpoint_bytes"] == 1 and final["checkpoints_from_path"] == 1, final
    assert final["checkpoint_sha256"] == file_sha256(good)
    assert final.get("rejected_checkpoint", 0) == 0 and final.get("rejected_checkpoint_hash", 0) == 0, final
    assert f"is outside the checkpoint_dir {allowed}" in log_text and "contains '..'" in log_text
    assert f"(real path {evil})" in log_text
    assert proc.returncode == 0, log_text
