"""Lockstep steps/s of the whole graph against raw two-process rclpy ping-pong, in one run.

graph: mpr_ros.launch starts simulator_bridge, encoder_node and agent_node (separate processes); a listener in
this process timestamps the first episode_start and the last episode_end; steps/s = env steps / that time.
One lockstep step is observation -> representation -> action -> (joint_action, reward, next observation).
ping-pong: this process publishes Float64MultiArray(40) on ping, a second process echoes it on pong
(reliable, keep_last 1000); round trips/s over N sequential round trips. Goal: graph >= 0.5x ping-pong.

Usage: python bench/graph_steps.py [--episodes 20] [--round-trips 2000] [--out graph_steps.csv]
"""
import argparse
import csv
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def qos():
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def pong_main() -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from std_msgs.msg import Float64MultiArray
    rclpy.init()
    node = rclpy.create_node("bench_pong")
    pub = node.create_publisher(Float64MultiArray, "pong", qos())
    node.create_subscription(Float64MultiArray, "ping", pub.publish, qos())
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def ping_pong(round_trips: int, env: dict) -> float:
    import rclpy
    from std_msgs.msg import Float64MultiArray
    child = subprocess.Popen([sys.executable, __file__, "--pong"], env=env)
    try:
        node = rclpy.create_node("bench_ping")
        got = threading.Event()
        pub = node.create_publisher(Float64MultiArray, "ping", qos())
        node.create_subscription(Float64MultiArray, "pong", lambda m: got.set(), qos())
        msg = Float64MultiArray(data=[float(i) for i in range(40)])
        deadline = time.monotonic() + 60
        while (pub.get_subscription_count() < 1 or node.count_publishers("pong") < 1) \
                and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        for _ in range(20):  # warm-up, also waits for the reverse path
            got.clear()
            pub.publish(msg)
            while not got.is_set():
                rclpy.spin_once(node, timeout_sec=0.5)
        t0 = time.perf_counter()
        for _ in range(round_trips):
            got.clear()
            pub.publish(msg)
            while not got.is_set():
                rclpy.spin_once(node, timeout_sec=0.5)
        rate = round_trips / (time.perf_counter() - t0)
        node.destroy_node()
        return rate
    finally:
        child.terminate()
        child.wait(timeout=10)


def graph(episodes: int, env: dict) -> tuple[float, int]:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from msg_bridge.contract import EPISODE_END, EPISODE_START, parse_episode_event
    from msg_bridge.qos import EVENT_QOS
    node = rclpy.create_node("bench_graph", namespace="/bench")
    times = {"start": None, "end": None, "steps": 0, "ended": 0}

    def on_episode(msg):
        ev = parse_episode_event(msg)
        if ev["kind"] == EPISODE_START and times["start"] is None:
            times["start"] = time.perf_counter()
        elif ev["kind"] == EPISODE_END:
            times["end"] = time.perf_counter()
            times["steps"] += ev["steps"]
            times["ended"] += 1
    node.create_subscription(DiagnosticStatus, "episode", on_episode, EVENT_QOS)
    launcher = subprocess.Popen([sys.executable, "-m", "mpr_ros.launch", "--episodes", str(episodes),
                                 "--ns", "/bench", "--no-monitor", "--opponents", "train"],
                                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while launcher.poll() is None:
        rclpy.spin_once(node, timeout_sec=0.05)
    for _ in range(20):
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    if launcher.returncode != 0 or times["ended"] < episodes:
        raise RuntimeError(f"graph run failed: launcher exit {launcher.returncode}, "
                           f"{times['ended']} episodes")
    return times["steps"] / (times["end"] - times["start"]), times["steps"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=20, help="graph episodes (25 steps each)")
    p.add_argument("--round-trips", type=int, default=2000)
    p.add_argument("--pong", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, help="append the figures to this CSV")
    args = p.parse_args(argv)
    if args.pong:
        return pong_main()
    env = dict(os.environ)
    paths = [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x]
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + paths)
    import rclpy
    rclpy.init()
    try:
        pp = ping_pong(args.round_trips, env)
        steps_s, steps = graph(args.episodes, env)
    finally:
        rclpy.try_shutdown()
    ratio = steps_s / pp
    print(f"raw rclpy ping-pong, two processes, Float64MultiArray(40), reliable: {pp:8.0f} round trips/s")
    print(f"graph lockstep (bridge + encoder + agent processes), {steps} steps:   {steps_s:8.0f} steps/s")
    print(f"ratio {ratio:.2f}x (goal >= 0.5x)")
    if args.out:
        row = {"ping_pong_round_trips_s": round(pp, 1), "graph_steps_s": round(steps_s, 1),
               "graph_steps": steps, "ratio": round(ratio, 3)}
        new = not args.out.exists()
        with open(args.out, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)
    return 0


if __name__ == "__main__":
    sys.exit(main())
