"""A fleet's soak: N robots (bridge, encoder_node, agent_node each) into one recorder and one online trainer.

``mpr_graph --fleet N --train --record BAG`` runs until every bridge has played ``--episodes`` episodes.
Beside it, this script's own node subscribes to every per-step and per-episode topic of each robot with the
contract's QoS (an independent receiver), and every ``--sample-every`` seconds it reads each node process's
resident memory and CPU time from /proc (Linux). Afterwards:

- published: each bridge's own totals (its ``done:`` line: observations, joint actions and rewards, episode
  events); in the bag: the same topics counted by the mcap library's reader. ``lost`` = published - bagged.
- the topics of encoder_node and agent_node (representation, nearest_opponent, action), which keep no totals
  of their own in a log: the bag against this script's receiver, message keys and all.
- every episode a bridge completed is assembled from the bag by the offline trainer's reader, per source.
- the trainer refitted, and its last checkpoint holds every robot's episodes (``sources``).
- memory: each process's RSS at the end against its RSS when warm-up ended (``--warmup`` of the run's
  duration); CPU: each process's share of one core over the run.

Writes OUT/summary.csv (one row per robot and topic, then one per process), OUT/samples.csv (the time series),
OUT/config.json; prints a verdict and exits 1 when anything was lost or did not hold.

Usage: python bench/fleet_soak.py --robots 4 --episodes 2000 --out results/bench_fleet_soak
       (about 10 minutes on a 2-core machine; the suite runs a 60 s version, test/test_fleet_soak.py)
"""
import argparse
import ast
import json
import os
import re
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BRIDGE_TOPICS = ("observation", "joint_action", "reward", "episode")
NODE_TOPICS = ("representation", "action", "nearest_opponent")
STEP_TOPICS = ("observation", "joint_action", "reward", "representation", "action")
DONE = re.compile(r"\[(\S+)\.simulator_bridge\]: done: \d+ episodes, (\{.*\})")
STARTED = re.compile(r"\[launch\] started (\w+) \(pid (\d+)\)")
RUNNING = "subscribers matched; starting"  # a bridge's first episode begins
PAGE = os.sysconf("SC_PAGE_SIZE")
TICK = os.sysconf("SC_CLK_TCK")


def proc_sample(pid: int) -> tuple[float, float] | None:
    """(resident MB, CPU seconds) of a process from /proc, or None when it is gone."""
    try:
        rss_pages = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return None
    return rss_pages * PAGE / 1e6, (int(fields[11]) + int(fields[12])) / TICK  # utime, stime


class Receiver:
    """This script's node: per robot and topic, the count and the (episode, step) keys it received.

    Raw subscriptions on the EventsExecutor, the step keys parsed from the CDR bytes (unpack_step_cdr): four
    flat-out robots bring about 2,000 messages/s, more than a deserializing SingleThreadedExecutor in a
    thread of this script takes (it had taken a quarter of them when the graph ended)."""

    def __init__(self, robots: list[str], domain: int):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.experimental import EventsExecutor
        from rclpy.node import Node
        from std_msgs.msg import Float64MultiArray
        from msg_bridge.contract import unpack_step_cdr
        from rclpy.qos import QoSProfile
        from msg_bridge.qos import TOPIC_QOS
        self.rclpy, self.unpack_step_cdr = rclpy, unpack_step_cdr
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = Node("soak_receiver", context=self.ctx)
        self.executor = EventsExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.counts: Counter = Counter()
        self.keys = defaultdict(set)
        for ns in robots:
            for topic in (*BRIDGE_TOPICS, *NODE_TOPICS):
                kind = DiagnosticStatus if topic in ("episode", "nearest_opponent") else Float64MultiArray
                # the contract's profile with a deep history: this Python receiver may fall behind the
                # nodes, and a reader's keep_last depth drops what it has not taken yet
                contract = TOPIC_QOS[topic]
                qos = QoSProfile(history=contract.history, depth=100_000, reliability=contract.reliability,
                                 durability=contract.durability)
                self.node.create_subscription(kind, f"{ns}/{topic}", self._on(ns, topic), qos, raw=True)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _on(self, ns, topic):
        def on(data):
            self.counts[(ns, topic)] += 1
            if topic in STEP_TOPICS:
                self.keys[(ns, topic)].add(self.unpack_step_cdr(data).key)
        return on

    def _spin(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.1)

    def drain(self, quiet_s: float = 2.0, timeout: float = 60.0) -> None:
        """Wait until no message has arrived for ``quiet_s`` (what it holds untaken is taken), at most
        ``timeout`` s."""
        deadline, last, since = time.monotonic() + timeout, None, time.monotonic()
        while time.monotonic() < deadline:
            total = sum(self.counts.values())
            if total != last:
                last, since = total, time.monotonic()
            elif time.monotonic() - since >= quiet_s:
                return
            time.sleep(0.2)

    def close(self):
        self._stop.set()
        self._thread.join(timeout=10)
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.ctx)


def bag_counts(bag: Path):
    """Per topic, the messages in the bag and the (episode, step) keys of the step topics (mcap library)."""
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray
    from msg_bridge.contract import unpack_step
    counts, keys = Counter(), defaultdict(set)
    for path in sorted(bag.glob("*.mcap")):
        with open(path, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages():
                counts[channel.topic] += 1
                role = channel.topic.rsplit("/", 1)[-1]
                if role in STEP_TOPICS and schema.name == "std_msgs/msg/Float64MultiArray":
                    keys[channel.topic].add(unpack_step(deserialize_message(message.data,
                                                                            Float64MultiArray)).key)
    return counts, keys


def published(totals: dict, topic: str) -> int:
    """What a bridge published on ``topic``, from its own counters."""
    if topic == "observation":
        return totals["observations_published"] + totals.get("observations_republished", 0)
    if topic in ("joint_action", "reward"):
        return totals["actions_accepted"]
    ended = sum(v for k, v in totals.items() if k.startswith("episodes_") and k != "episodes_started")
    return totals["episodes_started"] + ended  # episode: a start and an end event per episode


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=4)
    p.add_argument("--episodes", type=int, default=2000, help="per robot")
    p.add_argument("--refit-every", type=int, default=200)
    p.add_argument("--sample-every", type=float, default=5.0, help="seconds between /proc samples")
    p.add_argument("--warmup", type=float, default=0.2,
                   help="fraction of the time from the last bridge's first episode to the end that is "
                        "warm-up")
    p.add_argument("--max-growth", type=float, default=0.10,
                   help="a process whose resident memory grows more after warm-up fails the soak")
    p.add_argument("--seed", type=int, default=0, help="robot i plays seed + i")
    p.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "227")))
    p.add_argument("--out", type=Path, required=True, help="folder for the CSVs, the config and the bag")
    p.add_argument("--keep-bag", action="store_true", help="keep OUT/bag (it is deleted after the checks)")
    args = p.parse_args(argv)
    if args.out.exists() and any(args.out.iterdir()):
        p.error(f"--out {args.out} exists and is not empty")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "config.json").write_text(json.dumps({**vars(args), "out": str(args.out)}, indent=1) + "\n")
    robots = [f"/soak/robot{i + 1}" for i in range(args.robots)]
    bag, phi = args.out / "bag", args.out / "train" / "phi.safetensors"
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")

    receiver = Receiver(robots, args.domain)
    # the bridge also waits for this script's receiver: agent, encoder, trainer, recorder and it
    cmd = [sys.executable, "-m", "mpr_ros.nodes.launch", "--fleet", str(args.robots), "--ns", "/soak",
           "--opponents", "train", "--seed", str(args.seed), "--episodes", str(args.episodes), "--train",
           "--refit-every", str(args.refit_every), "--epochs", "1", "--train-output", str(phi),
           "--record", str(bag), "--no-monitor", "--min-subscribers", "5", "--stop-timeout", "120"]
    t0 = time.monotonic()
    launcher = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)
    lines, pids, running = [], {}, []

    def read():
        for line in launcher.stdout:
            lines.append(line)
            if RUNNING in line:
                running.append(time.monotonic() - t0)
            m = STARTED.search(line)
            if m:
                pids[m.group(1)] = int(m.group(2))
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    samples = []
    while launcher.poll() is None:
        now = time.monotonic() - t0
        for name, pid in list(pids.items()):
            s = proc_sample(pid)
            if s is not None:
                samples.append({"t_s": round(now, 1), "process": name, "rss_mb": round(s[0], 2),
                                "cpu_s": round(s[1], 2)})
        time.sleep(args.sample_every)
    wall = time.monotonic() - t0
    reader.join(timeout=10)
    receiver.drain()  # what reached its reader's history before the graph ended is still taken
    receiver.close()
    text = "".join(lines)
    (args.out / "graph.log").write_text(text)

    totals = {"/" + m.group(1).replace(".", "/"): ast.literal_eval(m.group(2))
              for m in DONE.finditer(text)}
    counts, keys = bag_counts(bag)
    from msg_bridge.bag import read_bag
    from mpr_ros.checkpoint import load_checkpoint
    found = read_bag(bag)
    assembled = Counter(e.source for e in found.episodes)
    written = sorted(phi.parent.glob("phi_*.safetensors"), key=lambda q: int(q.stem.split("_")[1]))
    last_sources = load_checkpoint(written[-1])[1].get("sources") if written else None

    rows, problems = [], []
    if launcher.returncode != 0:
        problems.append(f"mpr_graph exit code {launcher.returncode}")
    for ns in robots:
        t = totals.get(ns)
        if t is None:
            problems.append(f"{ns}: no done line from its bridge")
            continue
        for topic in (*BRIDGE_TOPICS, *NODE_TOPICS):
            name = f"{ns}/{topic}"
            sent = published(t, topic) if topic in BRIDGE_TOPICS else None
            row = {"robot": ns, "topic": topic, "published": "" if sent is None else sent,
                   "received_here": receiver.counts[(ns, topic)], "bagged": counts[name],
                   "lost": "" if sent is None else sent - counts[name],
                   "keys_equal": "" if topic not in STEP_TOPICS else keys[name] == receiver.keys[(ns, topic)]}
            rows.append(row)
            if sent is not None and sent != counts[name]:
                problems.append(f"{name}: published {sent}, bagged {counts[name]}")
            if sent is None and counts[name] != receiver.counts[(ns, topic)]:
                problems.append(f"{name}: received here {receiver.counts[(ns, topic)]}, "
                                f"bagged {counts[name]}")
            if row["keys_equal"] is False:
                problems.append(f"{name}: the bag's (episode, step) keys differ from those received here")
        complete = t["episodes_complete"]
        rows.append({"robot": ns, "topic": "episodes complete / assembled", "published": complete,
                     "received_here": "", "bagged": assembled[ns], "lost": complete - assembled[ns],
                     "keys_equal": ""})
        if assembled[ns] != t["episodes_complete"]:
            problems.append(f"{ns}: {t['episodes_complete']} episodes complete, {assembled[ns]} assembled")
    if last_sources != robots:
        problems.append(f"the last checkpoint's sources are {last_sources}, expected {robots}")

    # warm-up counts from the last bridge's first episode (imports and discovery before it are start-up)
    start = max(running) if running else 0.0
    warm = start + args.warmup * (wall - start)
    procs = []
    for name in sorted({s["process"] for s in samples}):
        series = [s for s in samples if s["process"] == name]
        after = [s for s in series if s["t_s"] >= warm]
        if len(after) < 2:
            continue
        growth = after[-1]["rss_mb"] / after[0]["rss_mb"] - 1
        cpu = (series[-1]["cpu_s"] - series[0]["cpu_s"]) / max(series[-1]["t_s"] - series[0]["t_s"], 1e-9)
        procs.append({"robot": "", "topic": f"process {name}", "published": "",
                      "received_here": f"rss {after[0]['rss_mb']:.1f} -> {after[-1]['rss_mb']:.1f} MB",
                      "bagged": f"growth {100 * growth:+.1f}%", "lost": f"cpu {100 * cpu:.0f}% of a core",
                      "keys_equal": ""})
        if growth > args.max_growth:
            problems.append(f"{name}: resident memory grew {100 * growth:.1f}% after warm-up")
    summary = rows + procs + [{"robot": "", "topic": "run", "published": sum(
        t.get("episodes_complete", 0) for t in totals.values()), "received_here": f"wall {wall:.0f} s",
        "bagged": f"refits {len(written)}", "lost": f"last sources {last_sources}",
        "keys_equal": not problems}]
    from results_csv import append_rows  # bench/, this script's folder
    append_rows(args.out / "summary.csv", summary)
    if samples:
        append_rows(args.out / "samples.csv", samples)
    if not args.keep_bag:
        import shutil
        shutil.rmtree(bag, ignore_errors=True)
    lost = sum(r["lost"] for r in rows if isinstance(r["lost"], int) and r["topic"] in BRIDGE_TOPICS)
    print(f"fleet soak: {args.robots} robots, {wall:.0f} s, "
          f"{sum(counts.values())} messages bagged, {lost} of the bridges' lost, {len(written)} refits, "
          f"last checkpoint's sources {last_sources}")
    for line in problems:
        print("PROBLEM:", line)
    print("OK" if not problems else f"{len(problems)} problem(s)")
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    raise SystemExit(main())
