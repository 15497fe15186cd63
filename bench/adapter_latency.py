"""Latency adapter_node adds per sample: typed topics -> adapter_node -> subscriber, against the same
publisher publishing the contract's observation message directly -> subscriber, in one run.

    python bench/adapter_latency.py [--samples 1000] [--rate-hz 100]   # appends to bench/adapter_latency.csv

One process holds the publisher and the subscriber (two rclpy contexts, so two DDS participants, as two
processes would be); adapter_node runs in its own process with config/push_robot.yaml's mapping, sampling at
each /other/cmd_vel message (``trigger``: the last typed message of a sample, so no clock tick is waited for)
in windows of 26 samples. The peer that isolates the hop: the same 4 typed messages to a relay process that
publishes one packed observation at the last of them (what any adapter process costs, its mapping aside).
The three paths alternate, a third of a period apart. Per sample the clock starts before the publisher
publishes (the 4 typed messages, or the packed observation) and stops when the subscriber's callback has the
observation. Reports p50 / p99 of all three, the adapter's difference to direct (the issue's bound: at most
0.3 ms added at p50) and to the relay (its mapping), the ratio to direct, the machine's 1-minute load
average, and, measured in this process without DDS, the CPU time per sample of the adapter's and the direct
path's work (``cpu_per_sample``).
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "bench"), str(REPO / "tools")]

from results_csv import append_rows  # noqa: E402

DOMAIN = 198
WARMUP = 50


def cpu_per_sample(config_path: Path, samples: int) -> tuple[float, float]:
    """In this process, no DDS: (adapter, direct) microseconds of CPU per sample. Adapter: the Sampler on the
    4 typed messages' CDR bytes (as adapter_node's raw subscriptions hand them over), serializing what it
    publishes. Direct: packing and serializing the observation."""
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message

    from msg_bridge.adapter import Sampler
    from msg_bridge.contract import pack_step
    from mpr_ros.envs.push import EGO_OBS_LABELS
    from mpr_ros.nodes.adapter_node import load

    config, _ = load(str(config_path))
    sampler = Sampler(config)
    raw = [(t, serialize_message(Odometry() if "odom" in t else Twist()))
           for t in ("/robot/odom", "/other/odom", "/robot/cmd_vel", "/other/cmd_vel")]
    t0 = time.perf_counter_ns()
    for i in range(samples):
        for topic, data in raw:
            for o in sampler.receive_raw(topic, data, i * 10_000_000 + 1):
                if o.role != "drop":
                    serialize_message(o.msg)
    adapter = (time.perf_counter_ns() - t0) / samples / 1e3
    t0 = time.perf_counter_ns()
    for i in range(samples):
        serialize_message(pack_step(0, i, EGO_OBS_LABELS, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]))
    return adapter, (time.perf_counter_ns() - t0) / samples / 1e3


TYPED = ("/robot/odom", "/other/odom", "/robot/cmd_vel", "/other/cmd_vel")


def relay_main() -> int:
    """The peer that does an adapter's hop without its mapping: the 4 typed topics (under /relay) taken raw,
    and at each /relay/other/cmd_vel one observation packed and published."""
    import rclpy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import Float64MultiArray

    from msg_bridge.contract import pack_step
    from msg_bridge.qos import STEP_QOS
    from mpr_ros.envs.push import EGO_OBS_LABELS

    rclpy.init()
    node = rclpy.create_node("bench_relay")
    pub = node.create_publisher(Float64MultiArray, "/relay/observation", STEP_QOS)
    count = [0]

    def on_trigger(data):
        pub.publish(pack_step(0, count[0], EGO_OBS_LABELS, [0.0] * len(EGO_OBS_LABELS)))
        count[0] += 1
    for t in TYPED:
        callback = on_trigger if t == "/other/cmd_vel" else (lambda data: None)
        kind = Odometry if "odom" in t else Twist
        node.create_subscription(kind, "/relay" + t, callback, STEP_QOS, raw=True)
    executor = EventsExecutor()
    executor.add_node(node)
    try:
        while rclpy.ok():  # rclpy's SIGINT handler shuts the context down
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return 0


def main(argv=None) -> int:
    import rclpy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    from msg_bridge.contract import pack_step
    from msg_bridge.qos import STEP_QOS
    from mpr_ros.envs.push import EGO_OBS_LABELS

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--rate-hz", type=float, default=100.0)
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "adapter_latency.csv")
    ap.add_argument("--relay", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.relay:
        return relay_main()
    config = yaml.safe_load((REPO / "config" / "push_robot.yaml").read_text())
    config.update(trigger="/other/cmd_vel", rate_hz=args.rate_hz, reward=None,
                  episodes={"window": 26, "label": "bench"})
    for t in ("/robot/reward", "/robot/episode", "/robot/opponent"):
        config["topics"].pop(t)
    tmp = Path(tempfile.mkdtemp())
    (tmp / "map.yaml").write_text(yaml.safe_dump(config))
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    adapter = subprocess.Popen([sys.executable, "-m", "mpr_ros.nodes.adapter_node", "--ros-args", "-r",
                                "__ns:=/bench", "-p", f"config:={tmp / 'map.yaml'}"], cwd=REPO, env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    relay = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--relay"], cwd=REPO, env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    contexts = []
    try:
        def context():
            ctx = rclpy.Context()
            rclpy.init(context=ctx, domain_id=DOMAIN)
            contexts.append(ctx)
            return ctx
        pub_node = rclpy.create_node("bench_publisher", context=context())
        sub_node = rclpy.create_node("bench_subscriber", context=context())
        qos = STEP_QOS
        typed = {t: pub_node.create_publisher(Odometry if "odom" in t else Twist, t, qos) for t in TYPED}
        relayed = {t: pub_node.create_publisher(Odometry if "odom" in t else Twist, "/relay" + t, qos)
                   for t in TYPED}
        direct = pub_node.create_publisher(Float64MultiArray, "/direct/observation", qos)
        received: dict[str, dict[int, int]] = {"adapter": {}, "direct": {}, "relay": {}}

        def on_adapter(msg):  # target_dx = -x of /robot/odom, which carries the sample's index
            received["adapter"][int(round(-msg.data[2]))] = time.perf_counter_ns()

        def on_direct(msg):
            received["direct"][int(msg.data[1])] = time.perf_counter_ns()

        def on_relay(msg):
            received["relay"][int(msg.data[1])] = time.perf_counter_ns()
        sub_node.create_subscription(Float64MultiArray, "/relay/observation", on_relay, qos)
        sub_node.create_subscription(Float64MultiArray, "/bench/observation", on_adapter, qos)
        sub_node.create_subscription(Float64MultiArray, "/direct/observation", on_direct, qos)
        executor = SingleThreadedExecutor(context=contexts[1])
        executor.add_node(sub_node)
        stop = threading.Event()
        spinner = threading.Thread(target=lambda: [executor.spin_once(timeout_sec=0.05)
                                                   for _ in iter(stop.is_set, True)], daemon=True)
        spinner.start()
        deadline = time.monotonic() + 60
        while not (all(p.get_subscription_count() for p in [*typed.values(), *relayed.values(), direct])
                   and sub_node.count_publishers("/bench/observation")
                   and sub_node.count_publishers("/relay/observation")):
            if time.monotonic() > deadline:
                raise SystemExit("adapter_node did not come up within 60 s")
            time.sleep(0.05)
        time.sleep(0.5)
        period = 1.0 / args.rate_hz
        rng = np.random.default_rng(0)
        sent: dict[str, dict[int, int]] = {"adapter": {}, "direct": {}, "relay": {}}
        twist = Twist()
        twist.linear.x = 1.0
        # the paths alternate, a third of a period apart, so that all see the same load on the machine
        for i in range(args.samples):
            for path in ("direct", "relay", "adapter"):
                robot, other = Odometry(), Odometry()
                robot.pose.pose.position.x, other.pose.pose.position.x = float(i), rng.normal()
                t0 = time.perf_counter_ns()
                if path == "direct":
                    direct.publish(pack_step(0, i, EGO_OBS_LABELS, [-robot.pose.pose.position.x, 0.0,
                                                                    other.pose.pose.position.x
                                                                    - robot.pose.pose.position.x, 0.0, 0.0,
                                                                    0.0]))
                else:
                    pubs = typed if path == "adapter" else relayed
                    pubs["/robot/odom"].publish(robot)
                    pubs["/other/odom"].publish(other)
                    pubs["/robot/cmd_vel"].publish(twist)
                    pubs["/other/cmd_vel"].publish(twist)
                sent[path][i] = t0
                time.sleep(max(0.0, period / 3 - (time.perf_counter_ns() - t0) / 1e9))
        time.sleep(0.5)
        stop.set()
        spinner.join()
    finally:
        for p in (adapter, relay):
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for ctx in contexts:
            rclpy.try_shutdown(context=ctx)
    adapter_cpu, direct_cpu = cpu_per_sample(tmp / "map.yaml", args.samples)
    stats = {}
    load = os.getloadavg()[0]
    for path in ("direct", "relay", "adapter"):
        lat = np.array([received[path][i] - sent[path][i] for i in range(WARMUP, args.samples)
                        if i in received[path]]) / 1e6
        stats[path] = (float(np.percentile(lat, 50)), float(np.percentile(lat, 99)), len(lat))
    row = {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "samples": args.samples - WARMUP,
           "rate_hz": args.rate_hz, "direct_received": stats["direct"][2],
           "relay_received": stats["relay"][2], "adapter_received": stats["adapter"][2],
           "direct_p50_ms": round(stats["direct"][0], 4), "direct_p99_ms": round(stats["direct"][1], 4),
           "adapter_p50_ms": round(stats["adapter"][0], 4), "adapter_p99_ms": round(stats["adapter"][1], 4),
           "relay_p50_ms": round(stats["relay"][0], 4), "relay_p99_ms": round(stats["relay"][1], 4),
           "added_p50_ms": round(stats["adapter"][0] - stats["direct"][0], 4),
           "mapping_p50_ms": round(stats["adapter"][0] - stats["relay"][0], 4),
           "ratio_p50": round(stats["adapter"][0] / stats["direct"][0], 3),
           "adapter_cpu_us": round(adapter_cpu, 1), "direct_cpu_us": round(direct_cpu, 1),
           "added_cpu_us": round(adapter_cpu - direct_cpu, 1),
           "cpus": os.cpu_count(), "load_1min": round(load, 2)}
    append_rows(args.out, [row])
    print(row)
    return 0


if __name__ == "__main__":
    sys.exit(main())
