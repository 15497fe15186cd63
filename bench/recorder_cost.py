"""The recorder's CPU per message: one publisher process, one recorder, a fixed total rate, the variants
alternating in one run.

The publisher (this script with ``--publish``) is one node publishing the contract's messages in 4
namespaces (/robot1..4) on the 7 topics a fleet's recorder takes per step: observation, joint_action, reward,
representation, action, nearest_opponent (one per step each) and episode (a start and an end per 25-step
episode), with the contract's QoS, paced to ``--rate`` messages/s in all, ``--seconds`` long. The recorder
(mpr_ros.nodes.recorder, its own process, as mpr_graph starts it) records those 28 topics with each variant's
parameters; it logs ready once every topic has a publisher matched, and the publisher waits for the
recorder's subscriptions before its first message.

Variants: ``single`` (the SingleThreadedExecutor, middleware timestamps: the recorder before this bench),
``events`` (the EventsExecutor, middleware timestamps), ``receive`` (the EventsExecutor, the recorder's own
clock). The rounds alternate them (single, events, receive, single, ...), so a busier moment of the machine
falls on each alike; compare the ratios, not absolute times.

Per trial: the recorder's CPU seconds (utime + stime from /proc) from the publisher's first message to 0.5 s
after every writer has had all its messages acknowledged (``acked``; the publisher waits up to 60 s for that
before it exits, since a reliable writer resends what a reader has not acknowledged only while it lives),
over the messages published (us/msg) and over the time (share of one core); its resident
memory at the end, and the publisher's peak (what its writers' histories hold through a stall); the messages
in the bag against those published (``lost``). ``--stall S`` SIGSTOPs the
recorder for S s from a third of the way in (then SIGCONT), to see what a stalled recorder keeps.

Usage: python bench/recorder_cost.py [--rate 1200] [--seconds 20] [--rounds 3] [--out results/...csv]
       (a ROS_DOMAIN_ID of its own: --domain, or the environment's)
"""
import argparse
import os
import re
import resource
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

from results_csv import append_rows  # bench/, this script's folder

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
ROBOTS = ("/robot1", "/robot2", "/robot3", "/robot4")
STEP_TOPICS = ("observation", "joint_action", "reward", "representation", "action", "nearest_opponent")
EPISODE_LENGTH = 25
VARIANTS = {"single": ("single", "middleware"), "events": ("events", "middleware"),
            "receive": ("events", "receive")}
PAGE = os.sysconf("SC_PAGE_SIZE")
TICK = os.sysconf("SC_CLK_TCK")


def proc_sample(pid: int) -> tuple[float, float]:
    """(resident MB, CPU seconds) of a process from /proc."""
    rss_pages = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return rss_pages * PAGE / 1e6, (int(fields[11]) + int(fields[12])) / TICK


def publish(rate: float, seconds: float) -> None:
    """The publisher process: waits for a subscriber on each topic, prints START, publishes paced, prints
    the count per topic and END."""
    import rclpy
    from rclpy.duration import Duration
    from msg_bridge.contract import (EPISODE_END, EPISODE_START, TOPIC_TYPES, episode_event,
                                     nearest_opponent_status, pack_step)
    from msg_bridge.bag.schema import message_class
    from msg_bridge.qos import TOPIC_QOS

    rclpy.init()
    node = rclpy.create_node("recorder_cost_publisher")
    pubs = {(ns, t): node.create_publisher(message_class(TOPIC_TYPES[t]), f"{ns}/{t}", TOPIC_QOS[t])
            for ns in ROBOTS for t in STEP_TOPICS + ("episode",)}
    deadline = time.monotonic() + 60
    while any(p.get_subscription_count() < 1 for p in pubs.values()):
        if time.monotonic() > deadline:
            raise SystemExit("no recorder matched every topic within 60 s")
        time.sleep(0.05)
    time.sleep(0.5)  # the matched subscriptions' readers are set up on both sides
    labels = tuple(f"x{i}" for i in range(8))
    per_step = len(ROBOTS) * len(STEP_TOPICS) + len(ROBOTS) * 2 / EPISODE_LENGTH
    steps = int(rate * seconds / per_step)
    period = per_step / rate
    counts = Counter()
    print("START", flush=True)
    start = time.monotonic()
    for i in range(steps):
        episode, step = divmod(i, EPISODE_LENGTH)
        for ns in ROBOTS:
            if step == 0:
                pubs[ns, "episode"].publish(episode_event(EPISODE_START, episode, "d=0.5", "push",
                                                          EPISODE_LENGTH))
                counts[ns, "episode"] += 1
            for t in ("observation", "representation", "action", "joint_action", "reward"):
                pubs[ns, t].publish(pack_step(episode, step, labels, [0.1 * step] * len(labels)))
                counts[ns, t] += 1
            pubs[ns, "nearest_opponent"].publish(nearest_opponent_status(episode, step, "d=0.5", 0.1,
                                                                         False))
            counts[ns, "nearest_opponent"] += 1
            if step == EPISODE_LENGTH - 1:
                pubs[ns, "episode"].publish(episode_event(EPISODE_END, episode, "d=0.5", "push",
                                                          EPISODE_LENGTH, ret=1.0, steps=EPISODE_LENGTH))
                counts[ns, "episode"] += 1
        pause = start + (i + 1) * period - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    print(f"published {sum(counts.values())} in {time.monotonic() - start:.2f} s", flush=True)
    print("COUNTS " + " ".join(f"{ns}/{t}={n}" for (ns, t), n in sorted(counts.items())), flush=True)
    # a reliable writer resends what the recorder has not acknowledged only while it lives: wait for that
    acked = all(p.wait_for_all_acked(Duration(seconds=60)) for p in pubs.values())
    print(f"ACKED {acked}", flush=True)
    print(f"END max_rss_mb={resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3:.1f}", flush=True)
    node.destroy_node()
    rclpy.shutdown()


def wait_line(proc, pattern: str, timeout: float, log: list) -> str:
    """The first line of proc's stdout matching pattern (all lines kept in log)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(f"process exited before {pattern!r}:\n" + "".join(log[-30:]))
        log.append(line)
        if re.search(pattern, line):
            return line
    raise RuntimeError(f"no {pattern!r} within {timeout} s:\n" + "".join(log[-30:]))


def trial(variant: str, rate: float, seconds: float, stall: float, env: dict, tmp: Path, n: int) -> dict:
    from msg_bridge.bag import BagReader

    executor, timestamps = VARIANTS[variant]
    bag = tmp / f"{variant}_{n}"
    topics = ",".join(STEP_TOPICS + ("episode",))
    rec = subprocess.Popen(
        [sys.executable, "-u", "-m", "mpr_ros.nodes.recorder", "--ros-args", "-p", f"output:={bag}",
         "-p", f"namespaces:=[{','.join(ROBOTS)}]", "-p", f"topics:={topics}", "-p", f"wait_for:={topics}",
         "-p", f"executor:={executor}", "-p", f"timestamps:={timestamps}"],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    pub = subprocess.Popen([sys.executable, "-u", __file__, "--publish", "--rate", str(rate),
                            "--seconds", str(seconds)], cwd=REPO, env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    rec_log, pub_log = [], []
    try:
        wait_line(pub, "^START", 90, pub_log)
        _, cpu0 = proc_sample(rec.pid)
        t0 = time.monotonic()
        if stall:
            time.sleep(seconds / 3)
            os.kill(rec.pid, signal.SIGSTOP)
            time.sleep(stall)
            os.kill(rec.pid, signal.SIGCONT)
        wait_line(pub, "^published", seconds * 3 + 60, pub_log)
        counts_line = wait_line(pub, "^COUNTS", 10, pub_log)
        acked = wait_line(pub, "^ACKED", 90, pub_log).split()[1] == "True"
        time.sleep(0.5)  # the callbacks of the last messages acknowledged
        rss, cpu1 = proc_sample(rec.pid)
        elapsed = time.monotonic() - t0
        end_line = wait_line(pub, "^END", 30, pub_log)
        pub.wait(timeout=30)
        rec.send_signal(signal.SIGINT)
        out, _ = rec.communicate(timeout=60)
        rec_log.append(out)
    finally:
        for p in (rec, pub):
            if p.poll() is None:
                p.kill()
                p.wait()
    published = {k: int(v) for k, v in (kv.split("=") for kv in counts_line.split()[1:])}
    bagged = Counter(m.topic for m in BagReader(bag).messages())
    sent = sum(published.values())
    lost = Counter()
    for t, n_ in published.items():
        lost[t.rsplit("/", 1)[1]] += max(0, n_ - bagged.get(t, 0))
    cpu = cpu1 - cpu0
    return {"variant": variant, "executor": executor, "timestamps": timestamps, "round": n, "rate": rate,
            "seconds": seconds, "stall_s": stall, "published": sent, "acked": acked,
            "bagged": sum(bagged.values()),
            "lost": sum(lost.values()),
            "lost_by_topic": " ".join(f"{t}={n_}" for t, n_ in sorted(lost.items()) if n_) or "none",
            "recorder_cpu_s": round(cpu, 3), "us_per_msg": round(cpu / sent * 1e6, 1),
            "core_share": round(cpu / elapsed, 3), "rss_mb": round(rss, 1),
            "publisher_max_rss_mb": float(end_line.split("max_rss_mb=")[1])}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rate", type=float, default=1200.0, help="messages per second in all (default 1200)")
    p.add_argument("--seconds", type=float, default=20.0, help="seconds of publishing per trial (default 20)")
    p.add_argument("--rounds", type=int, default=3, help="rounds of every variant, alternating (default 3)")
    p.add_argument("--variants", default=",".join(VARIANTS), help=f"comma list of {', '.join(VARIANTS)}")
    p.add_argument("--stall", type=float, default=0.0, help="SIGSTOP the recorder this many s mid-trial")
    p.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    p.add_argument("--out", type=Path, default=None, help="CSV to append the rows to")
    p.add_argument("--publish", action="store_true", help=argparse.SUPPRESS)  # the publisher process
    args = p.parse_args()
    if args.publish:
        publish(args.rate, args.seconds)
        return 0
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = set(variants) - set(VARIANTS)
    if unknown:
        p.error(f"unknown variants {sorted(unknown)}; expected some of {', '.join(VARIANTS)}")
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    rows = []
    with tempfile.TemporaryDirectory(prefix="recorder_cost_") as tmp:
        for n in range(args.rounds):
            for variant in variants:
                row = trial(variant, args.rate, args.seconds, args.stall, env, Path(tmp), n)
                rows.append(row)
                print(", ".join(f"{k}={v}" for k, v in row.items()), flush=True)
    base = [r["us_per_msg"] for r in rows if r["variant"] == variants[0]]
    for variant in variants:
        mine = [r["us_per_msg"] for r in rows if r["variant"] == variant]
        print(f"{variant}: {sum(mine) / len(mine):.1f} us/msg on average, "
              f"{sum(mine) / sum(base):.2f} x {variants[0]}; lost "
              f"{sum(r['lost'] for r in rows if r['variant'] == variant)}")
    if args.out:
        append_rows(args.out, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
