"""Overload: more observations than encoder_node can encode, and a graph whose cores are all busy.

- A flood: this test publishes whole episodes (episode_start, then 26 observations) as fast as Python can,
  far faster than the encoder encodes them. What DDS holds for a slow reader is bounded by the contract's
  keep_last depth, and what waits for its episode_start by MAX_PENDING, so the encoder's memory stays bounded;
  every observation it received was encoded or dropped under a named reason; it keeps running, and the next
  episode published at the lockstep's pace is encoded whole.
- Busy cores: one busy-looping process per core beside the lockstep graph makes it slower, never wrong: its
  returns are the in-process evaluation's, exactly.
"""
import os
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from conftest import spin_until, start_node, stop_all
from msg_bridge.contract import EPISODE_START, episode_event, pack_step, parse_counters, unpack_step
from msg_bridge.qos import DIAGNOSTICS_QOS, EVENT_QOS, STEP_QOS
from test_graph import in_process, run_graph

DOMAIN_FLOOD, DOMAIN_BUSY = 225, 226  # this module's own
NS = "/flood"
LABELS = ("target_dx", "target_dy", "defender_dx", "defender_dy", "vel_x", "vel_y")
T = 25


def rss_mb(pid: int) -> float:
    return int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


class Flooder:
    """This test's node in NS: publishes episodes, counts representations, reads the encoder's counters."""

    def __init__(self):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN_FLOOD)
        self.node = Node("flooder", namespace=NS, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.obs_pub = self.node.create_publisher(Float64MultiArray, "observation", STEP_QOS)
        self.episode_pub = self.node.create_publisher(DiagnosticStatus, "episode", EVENT_QOS)
        self.reps, self.counters = set(), {}
        self.node.create_subscription(Float64MultiArray, "representation",
                                      lambda m: self.reps.add(unpack_step(m).key), STEP_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, DIAGNOSTICS_QOS)

    def _on_diag(self, msg):
        for status in msg.status:
            if status.name == f"{NS}/encoder_node":
                self.counters = parse_counters(status)

    def episode(self, e: int, paced: bool = False) -> None:
        self.episode_pub.publish(episode_event(EPISODE_START, e, "d=0.5", "push", T))
        if paced:  # its start taken first: after the flood the encoder may be anywhere, and an observation
            # that outruns its episode_start waits only when it is of the episode after the encoder's
            self.spin_until(lambda: self.counters.get("episode") == e, 30, f"the encoder in episode {e}")
        for t in range(T + 1):
            self.obs_pub.publish(pack_step(e, t, LABELS, [0.1 * t, -0.1, 0.2, 0.3, 0.0, 0.01 * e]))
            if paced:  # the lockstep's pace: each representation before the next observation
                self.spin_until(lambda: (e, t) in self.reps, 30, f"representation ({e}, {t})")

    def spin_until(self, cond, timeout, what):
        spin_until(self.executor, cond, timeout, what)

    def close(self):
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def test_a_flood_of_observations_is_bounded_counted_and_survived(tmp_path, reliability):
    flooder = Flooder()
    log_path = tmp_path / "flood.log"
    with open(log_path, "w") as log:
        encoder = start_node("encoder_node", NS, [], DOMAIN_FLOOD, log)
        try:
            flooder.spin_until(lambda: flooder.obs_pub.get_subscription_count() >= 1
                               and flooder.episode_pub.get_subscription_count() >= 1
                               and flooder.counters, 90, "the encoder")
            flooder.episode(0, paced=True)
            before = rss_mb(encoder.pid)
            sent, peaks = 0, []
            for burst in range(2):  # the second burst finds the first one's queues full: memory must not grow
                t0 = time.monotonic()
                for e in range(1 + burst * 400, 1 + (burst + 1) * 400):
                    flooder.episode(e)
                    sent += T + 1
                    flooder.executor.spin_once(timeout_sec=0)
                publish_rate = 400 * (T + 1) / (time.monotonic() - t0)
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline:  # until the encoder has taken everything it will take
                    received = flooder.counters.get("observations_received", 0)
                    flooder.executor.spin_once(timeout_sec=1.5)
                    if flooder.counters.get("observations_received", 0) == received:
                        break
                peaks.append(rss_mb(encoder.pid))
            last = 1 + 2 * 400
            flooder.episode(last, paced=True)  # still encoding, whole episodes at the lockstep's pace
            flooder.spin_until(lambda: flooder.counters.get("observations_processed", 0) > 0
                               and all((last, t) in flooder.reps for t in range(T + 1)), 60,
                               "the paced episode after the flood")
            time.sleep(2.5)
            flooder.executor.spin_once(timeout_sec=1.5)
            c = dict(flooder.counters)
            assert encoder.poll() is None, log_path.read_text()[-3000:]
        finally:
            flooder.close()
            stop_all([encoder])
    received, processed = c["observations_received"], c["observations_processed"]
    dropped = {k: v for k, v in c.items() if k.startswith("rejected_")}
    # each observation the encoder received was encoded or dropped under a reason (none waits any more)
    assert processed + c["rejected"] == received, c
    assert c["rejected"] == sum(dropped.values()) and c["rejected"] > 0, c
    assert received <= sent + 2 * (T + 1)  # the paced episodes' too
    # the flood really outran the encoder: it took fewer than it was sent (DDS kept the newest per reader)
    assert processed < sent, (c, sent)
    # bounded: the second burst, into queues the first filled, does not grow the process
    assert peaks[1] <= peaks[0] * 1.10 + 10, (before, peaks)
    reliability("a flood of observations into encoder_node", received, processed + c["rejected"],
                f"of {sent} sent as fast as Python publishes, those DDS's bounded queues delivered: each "
                f"encoded or dropped under a reason; memory flat across two bursts; the next paced episode "
                f"encoded whole")
    print(f"flood: published {publish_rate:.0f} obs/s; sent {sent}, received {received}, processed "
          f"{processed}, dropped {dropped}; RSS {before:.0f} -> {peaks[0]:.0f} -> {peaks[1]:.0f} MB")


def test_the_lockstep_graph_with_every_core_busy_is_slower_never_wrong(tmp_path, reliability):
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 2)]
    try:
        listener, diag, _ = run_graph(tmp_path, 0, ns="/busy", episodes=6, timeout=300, domain=DOMAIN_BUSY,
                                      bridge=["-p", "seed:=4", "-p", "opponents:=train"])
    finally:
        for p in busy:
            p.kill()
            p.wait()
    ends = sorted(listener.ends, key=lambda e: e["episode"])
    assert [e["status"] for e in ends] == ["complete"] * 6
    assert [e["return"] for e in ends] == in_process(4, "train", 6)  # exact, as on an idle machine
    assert diag["encoder_node"]["observations_processed"] == 6 * (T + 1)
    assert diag["encoder_node"]["rejected"] == 0
    reliability("a busy-looping process on every core beside the lockstep graph", 6, 6,
                "episodes, each complete with the in-process evaluation's return, exactly")
