"""Lockstep steps/s of the whole graph against raw two-process rclpy ping-pong, in one run.

graph: mpr_ros.nodes.launch starts simulator_bridge, encoder_node and agent_node (separate processes) with no
monitor; steps/s = env steps / time between the end of episode ``--warmup`` and the end of the last one, from
the time stamps of the bridge's 'episode N complete' log lines (the first episodes pay for the processes'
first calls). One lockstep step is observation -> representation -> action -> (joint_action, reward, next
observation): three one-way hops.
ping-pong: this process publishes Float64MultiArray(40) on ping, a second process echoes it on pong
(reliable, keep_last 1000); round trips/s over N sequential round trips: two one-way hops.

Both are measured with each rclpy executor: 'single' (SingleThreadedExecutor, what rclpy.spin uses: the
plain-rclpy peer of the goal) and 'events' (EventsExecutor, what the graph's nodes use by default). The graph
is also measured 'composed' (``mpr_graph --compose``: encoder_node and agent_node in one process, events
executor), where a step wakes two processes, as a ping-pong does. The machine is shared and noisy, so
``--rounds`` repeats all five measurements in turn and the ratios are the
medians over rounds, each ratio taken within one round. Goal: graph (events) >= 0.5x ping-pong (single).

Usage: python bench/graph_steps.py [--rounds 3] [--episodes 60] [--round-trips 3000] [--out graph_steps.csv]
"""
import argparse
import os
import re
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

from results_csv import append_rows  # bench/, this script's folder

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
EXECUTORS = ("single", "events")
GRAPHS = EXECUTORS + ("composed",)


def qos():
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def make_executor(kind: str):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    return EventsExecutor() if kind == "events" else SingleThreadedExecutor()


def pong_main(kind: str) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from std_msgs.msg import Float64MultiArray
    rclpy.init()
    node = rclpy.create_node("bench_pong")
    pub = node.create_publisher(Float64MultiArray, "pong", qos())
    node.create_subscription(Float64MultiArray, "ping", pub.publish, qos())
    executor = make_executor(kind)
    executor.add_node(node)
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def ping_pong(kind: str, round_trips: int, env: dict) -> float:
    import rclpy
    from std_msgs.msg import Float64MultiArray
    child = subprocess.Popen([sys.executable, __file__, "--pong", kind], env=env)
    node = rclpy.create_node(f"bench_ping_{kind}")
    executor = make_executor(kind)
    executor.add_node(node)
    try:
        got = threading.Event()
        pub = node.create_publisher(Float64MultiArray, "ping", qos())
        node.create_subscription(Float64MultiArray, "pong", lambda m: got.set(), qos())
        msg = Float64MultiArray(data=[float(i) for i in range(40)])
        deadline = time.monotonic() + 60
        while (pub.get_subscription_count() < 1 or node.count_publishers("pong") < 1) \
                and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)

        def trips(n: int) -> None:
            for _ in range(n):
                got.clear()
                pub.publish(msg)
                while not got.is_set():
                    executor.spin_once(timeout_sec=0.5)
        trips(50)  # warm-up, also waits for the reverse path
        t0 = time.perf_counter()
        trips(round_trips)
        return round_trips / (time.perf_counter() - t0)
    finally:
        executor.shutdown()
        node.destroy_node()
        child.terminate()
        child.wait(timeout=10)


EPISODE_LOG = re.compile(r"\[(\d+\.\d+)\] \[[^\]]*simulator_bridge\]: episode (\d+) complete vs \S+: return")


def graph(kind: str, episodes: int, warmup: int, env: dict) -> tuple[float, int]:
    """Steps/s between the end of episode ``warmup`` and the end of the last one, from the time stamps of
    the bridge's own 'episode N complete' log lines (no listener in the graph to wait for or to slow it)."""
    from mpr_ros.envs.push import PushConfig

    length = PushConfig().episode_length  # the launcher's default Push
    executor = "events" if kind == "composed" else kind
    launcher = subprocess.run([sys.executable, "-m", "mpr_ros.nodes.launch", "--episodes", str(episodes),
                               "--ns", f"/bench_{kind}", "--no-monitor", "--opponents", "train",
                               "--executor", executor] + (["--compose"] if kind == "composed" else []),
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ends = {int(e): float(t) for t, e in EPISODE_LOG.findall(launcher.stdout)}
    if launcher.returncode != 0 or sorted(ends) != list(range(episodes)):
        raise RuntimeError(f"graph run failed: launcher exit {launcher.returncode}, {len(ends)} of "
                           f"{episodes} episodes logged:\n{launcher.stdout[-2000:]}")
    steps = (episodes - 1 - warmup) * length
    return steps / (ends[episodes - 1] - ends[warmup]), steps


def measure_main(args, env: dict) -> int:
    """One measurement in a process of its own (no rclpy state shared between measurements); prints
    'rate steps'."""
    import rclpy
    what, kind = args.measure.split(":")
    if what == "graph":
        rate, steps = graph(kind, args.episodes, args.warmup, env)
    else:
        rclpy.init()
        try:
            rate, steps = ping_pong(kind, args.round_trips, env), args.round_trips
        finally:
            rclpy.try_shutdown()
    print(f"{rate} {steps}")
    return 0


def run_measure(what: str, args, env: dict) -> tuple[float, int]:
    out = subprocess.run([sys.executable, __file__, "--measure", what, "--episodes", str(args.episodes),
                          "--warmup", str(args.warmup), "--round-trips", str(args.round_trips)],
                         env=env, check=True, stdout=subprocess.PIPE, text=True).stdout.split()
    return float(out[-2]), int(out[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=3, help="repetitions of the four measurements")
    p.add_argument("--episodes", type=int, default=60, help="graph episodes per run (25 steps each)")
    p.add_argument("--warmup", type=int, default=2, help="graph episodes left out of the timing")
    p.add_argument("--round-trips", type=int, default=3000)
    p.add_argument("--pong", choices=EXECUTORS, help=argparse.SUPPRESS)
    p.add_argument("--measure",
                   choices=[f"ping_pong:{k}" for k in EXECUTORS] + [f"graph:{k}" for k in GRAPHS],
                   help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, help="append one row per round to this CSV")
    args = p.parse_args(argv)
    if args.pong:
        return pong_main(args.pong)
    env = dict(os.environ)
    paths = [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x]
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + paths)
    if args.measure:
        return measure_main(args, env)
    if args.rounds < 1 or args.episodes <= args.warmup or args.round_trips < 1:
        p.error("--rounds >= 1, --episodes > --warmup and --round-trips >= 1 are required")
    rows = []
    for r in range(args.rounds):
        row = {"round": r}
        for kind in EXECUTORS:
            row[f"ping_pong_{kind}_round_trips_s"] = round(run_measure(f"ping_pong:{kind}", args, env)[0], 1)
        for kind in GRAPHS:
            rate, steps = run_measure(f"graph:{kind}", args, env)
            row[f"graph_{kind}_steps_s"] = round(rate, 1)
        row["graph_steps"] = int(steps)
        row["ratio_events_vs_single"] = round(row["graph_events_steps_s"]
                                              / row["ping_pong_single_round_trips_s"], 3)
        row["ratio_events_vs_events"] = round(row["graph_events_steps_s"]
                                              / row["ping_pong_events_round_trips_s"], 3)
        row["ratio_single_vs_single"] = round(row["graph_single_steps_s"]
                                              / row["ping_pong_single_round_trips_s"], 3)
        row["ratio_composed_vs_single"] = round(row["graph_composed_steps_s"]
                                                / row["ping_pong_single_round_trips_s"], 3)
        rows.append(row)
        print(", ".join(f"{k} {v}" for k, v in row.items()), flush=True)

    def med(key):
        return statistics.median(row[key] for row in rows)
    print(f"\nmedians over {len(rows)} rounds ({rows[0]['graph_steps']} timed graph steps per run):")
    for kind in EXECUTORS:
        print(f"  raw rclpy ping-pong, {kind:6s} executor: {med(f'ping_pong_{kind}_round_trips_s'):8.0f} "
              "round trips/s")
    for kind in GRAPHS:
        what = "events executor, encoder+agent composed" if kind == "composed" else f"{kind:6s} executor"
        print(f"  graph lockstep,      {what}: {med(f'graph_{kind}_steps_s'):8.0f} steps/s")
    print(f"  graph (events) / ping-pong (single): {med('ratio_events_vs_single'):.2f}x (goal >= 0.5x)")
    print(f"  graph (events) / ping-pong (events): {med('ratio_events_vs_events'):.2f}x")
    print(f"  graph (single) / ping-pong (single): {med('ratio_single_vs_single'):.2f}x")
    print(f"  graph (composed) / ping-pong (single): {med('ratio_composed_vs_single'):.2f}x")
    if args.out:
        append_rows(args.out, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
