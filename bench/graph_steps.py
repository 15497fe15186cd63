"""Lockstep steps/s of the whole graph against raw rclpy ping-pong and a three-process ring, in one run.

graph: mpr_ros.nodes.launch starts simulator_bridge, encoder_node and agent_node (separate processes) with no
monitor; steps/s = env steps / time between the end of episode ``--warmup`` and the end of the last one, from
the time stamps of the bridge's 'episode N complete' log lines (the first episodes pay for the processes'
first calls). One lockstep step is observation -> representation -> action -> (joint_action, reward, next
observation): three one-way hops.
ping-pong: this process publishes Float64MultiArray(40) on ping, a second process echoes it on pong
(reliable, keep_last 1000); round trips/s over N sequential round trips: two one-way hops.
ring: the same with one more process, this process -> relay -> relay -> this process (ring0, ring1, ring2):
three one-way hops, as many as a lockstep step has, so the ring is the structural ceiling of the graph.

Both are measured with each rclpy executor: 'single' (SingleThreadedExecutor, what rclpy.spin uses: the
plain-rclpy peer of the goal) and 'events' (EventsExecutor, what the graph's nodes use by default). The graph
is also measured 'composed' (``mpr_graph --compose``: encoder_node and agent_node in one process, events
executor), where a step wakes two processes, as a ping-pong does. With ``--peer-ref REF`` the graph of
another commit (its tree exported, its own launcher) is measured beside this checkout's, events and composed,
so a change to the nodes is timed against the code before it. The machine is shared and noisy, so
``--rounds`` repeats all the measurements in turn and the ratios are the medians over rounds, each ratio
taken within one round. Goals: graph (events) >= 0.4x ping-pong (single) and >= 0.8x the ring (single);
composed >= 0.5x ping-pong (single).

With ``--poll-idle`` the host's idle CPUs are held in the kernel's polling idle state while it measures
(/dev/cpu_dma_latency at 0 us, as tuned's latency-performance profile holds it; root): a process woken by
a message then finds its core awake.

Usage: python bench/graph_steps.py [--rounds 3] [--episodes 60] [--round-trips 3000] [--peer-ref REF]
       [--poll-idle] [--out graph_steps.csv]
"""
import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from results_csv import append_rows, cpu_times, polling_idle, steal_percent  # bench/, this script's folder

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


def relay_main(kind: str, source: str, target: str) -> int:
    """Echo every message of topic ``source`` on ``target`` (the ping-pong's pong, the ring's relays)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from std_msgs.msg import Float64MultiArray
    rclpy.init()
    node = rclpy.create_node(f"bench_relay_{target}")
    pub = node.create_publisher(Float64MultiArray, target, qos())
    node.create_subscription(Float64MultiArray, source, pub.publish, qos())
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


def round_trips(kind: str, relays: int, round_trips: int, env: dict) -> float:
    """Round trips/s through ``relays`` echo processes: 1 is the ping-pong, 2 the three-process ring."""
    import rclpy
    from std_msgs.msg import Float64MultiArray
    topics = ["ping", "pong"] if relays == 1 else [f"ring{i}" for i in range(relays + 1)]
    children = [subprocess.Popen([sys.executable, __file__, "--relay", kind, source, target], env=env)
                for source, target in zip(topics, topics[1:])]
    node = rclpy.create_node(f"bench_ping_{kind}")
    executor = make_executor(kind)
    executor.add_node(node)
    try:
        got = threading.Event()
        pub = node.create_publisher(Float64MultiArray, topics[0], qos())
        node.create_subscription(Float64MultiArray, topics[-1], lambda m: got.set(), qos())
        msg = Float64MultiArray(data=[float(i) for i in range(40)])
        deadline = time.monotonic() + 60
        while (pub.get_subscription_count() < 1 or node.count_publishers(topics[-1]) < 1) \
                and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)

        def trips(n: int, resend_after: float = 0.0) -> None:
            for _ in range(n):
                got.clear()
                pub.publish(msg)
                sent = time.monotonic()
                while not got.is_set():
                    executor.spin_once(timeout_sec=0.5)
                    if resend_after and time.monotonic() - sent > resend_after:
                        pub.publish(msg)
                        sent = time.monotonic()
        # warm-up: a relay's own publisher may match its successor after the first messages went out
        # (volatile), so an unanswered one is sent again; then the path is whole and nothing is resent
        trips(50, resend_after=1.0)
        t0 = time.perf_counter()
        trips(round_trips)
        return round_trips / (time.perf_counter() - t0)
    finally:
        executor.shutdown()
        node.destroy_node()
        for child in children:
            child.terminate()
            child.wait(timeout=10)


RELAYS = {"ping_pong": 1, "ring": 2}


def export(ref: str, into: Path) -> Path:
    """The tree of ``ref`` (a commit or branch of this repository) written into ``into``."""
    archive = subprocess.run(["git", "-C", str(REPO), "archive", ref], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


EPISODE_LOG = re.compile(r"\[(\d+\.\d+)\] \[[^\]]*simulator_bridge\]: episode (\d+) complete vs \S+: return")


def graph(kind: str, episodes: int, warmup: int, env: dict, checkout: Path = REPO) -> tuple[float, int]:
    """Steps/s between the end of episode ``warmup`` and the end of the last one, from the time stamps of
    the bridge's own 'episode N complete' log lines (no listener in the graph to wait for or to slow it);
    the graph of the code in ``checkout``."""
    from mpr_ros.envs.push import PushConfig

    length = PushConfig().episode_length  # the launcher's default Push
    executor = "events" if kind == "composed" else kind
    env = dict(env, PYTHONPATH=os.pathsep.join([str(checkout)] + env["PYTHONPATH"].split(os.pathsep)[1:]))
    launcher = subprocess.run([sys.executable, "-m", "mpr_ros.nodes.launch", "--episodes", str(episodes),
                               "--ns", f"/bench_{kind}", "--no-monitor", "--opponents", "train",
                               "--executor", executor] + (["--compose"] if kind == "composed" else []),
                              cwd=checkout, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True)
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
    if what in ("graph", "peer"):
        checkout = args.peer if what == "peer" else REPO
        rate, steps = graph(kind, args.episodes, args.warmup, env, checkout)
    else:
        rclpy.init()
        try:
            rate = round_trips(kind, RELAYS[what], args.round_trips, env)
            steps = args.round_trips
        finally:
            rclpy.try_shutdown()
    print(f"{rate} {steps}")
    return 0


def run_measure(what: str, args, env: dict) -> tuple[float, int]:
    peer = ["--peer", str(args.peer)] if args.peer else []
    out = subprocess.run([sys.executable, __file__, "--measure", what, "--episodes", str(args.episodes),
                          "--warmup", str(args.warmup), "--round-trips", str(args.round_trips)] + peer,
                         env=env, check=True, stdout=subprocess.PIPE, text=True).stdout.split()
    return float(out[-2]), int(out[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=3, help="repetitions of the four measurements")
    p.add_argument("--episodes", type=int, default=60, help="graph episodes per run (25 steps each)")
    p.add_argument("--warmup", type=int, default=2, help="graph episodes left out of the timing")
    p.add_argument("--round-trips", type=int, default=3000)
    p.add_argument("--peer-ref", help="git ref whose graph is measured beside this checkout's")
    p.add_argument("--peer", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--relay", nargs=3, metavar=("KIND", "SOURCE", "TARGET"), help=argparse.SUPPRESS)
    p.add_argument("--measure", choices=[f"{w}:{k}" for w in RELAYS for k in EXECUTORS]
                   + [f"graph:{k}" for k in GRAPHS] + ["peer:events", "peer:composed"],
                   help=argparse.SUPPRESS)
    p.add_argument("--poll-idle", action="store_true",
                   help="hold idle CPUs in polling idle (/dev/cpu_dma_latency at 0; root) while measuring")
    p.add_argument("--out", type=Path, help="append one row per round to this CSV")
    args = p.parse_args(argv)
    if args.relay:
        return relay_main(*args.relay)
    env = dict(os.environ)
    paths = [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x]
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + paths)
    if args.measure:
        return measure_main(args, env)
    if args.rounds < 1 or args.episodes <= args.warmup or args.round_trips < 1:
        p.error("--rounds >= 1, --episodes > --warmup and --round-trips >= 1 are required")
    with tempfile.TemporaryDirectory(prefix="mpr-graph-peer-") as tmp:
        if args.peer_ref:
            args.peer = export(args.peer_ref, Path(tmp))
        with polling_idle(args.poll_idle):
            rows = measure_rounds(args, env)
    report(args, rows)
    return 0


def measure_rounds(args, env: dict) -> list[dict]:
    rows = []
    for r in range(args.rounds):
        row = {"round": r, "poll_idle": args.poll_idle}
        before = cpu_times()
        for what in RELAYS:
            for kind in EXECUTORS:
                row[f"{what}_{kind}_round_trips_s"] = round(run_measure(f"{what}:{kind}", args, env)[0], 1)
        for kind in GRAPHS:
            rate, steps = run_measure(f"graph:{kind}", args, env)
            row[f"graph_{kind}_steps_s"] = round(rate, 1)
            if args.peer and kind != "single":
                row[f"peer_{kind}_steps_s"] = round(run_measure(f"peer:{kind}", args, env)[0], 1)
        row["graph_steps"] = int(steps)
        row["steal_pct"] = steal_percent(before, cpu_times())
        row["ratio_events_vs_single"] = round(row["graph_events_steps_s"]
                                              / row["ping_pong_single_round_trips_s"], 3)
        row["ratio_events_vs_events"] = round(row["graph_events_steps_s"]
                                              / row["ping_pong_events_round_trips_s"], 3)
        row["ratio_single_vs_single"] = round(row["graph_single_steps_s"]
                                              / row["ping_pong_single_round_trips_s"], 3)
        row["ratio_composed_vs_single"] = round(row["graph_composed_steps_s"]
                                                / row["ping_pong_single_round_trips_s"], 3)
        row["ratio_events_vs_ring_single"] = round(row["graph_events_steps_s"]
                                                   / row["ring_single_round_trips_s"], 3)
        if args.peer:
            row["peer_ref"] = args.peer_ref
            for kind in ("events", "composed"):
                row[f"ratio_{kind}_vs_peer"] = round(row[f"graph_{kind}_steps_s"]
                                                     / row[f"peer_{kind}_steps_s"], 3)
        rows.append(row)
        print(", ".join(f"{k} {v}" for k, v in row.items()), flush=True)
    return rows


def report(args, rows: list[dict]) -> None:
    def med(key):
        return statistics.median(row[key] for row in rows)
    print(f"\nmedians over {len(rows)} rounds ({rows[0]['graph_steps']} timed graph steps per run):")
    for kind in EXECUTORS:
        print(f"  raw rclpy ping-pong, {kind:6s} executor: {med(f'ping_pong_{kind}_round_trips_s'):8.0f} "
              "round trips/s")
        print(f"  raw rclpy ring of 3, {kind:6s} executor: {med(f'ring_{kind}_round_trips_s'):8.0f} "
              "round trips/s")
    for kind in GRAPHS:
        what = "events executor, encoder+agent composed" if kind == "composed" else f"{kind:6s} executor"
        print(f"  graph lockstep,      {what}: {med(f'graph_{kind}_steps_s'):8.0f} steps/s")
    print(f"  graph (events) / ping-pong (single): {med('ratio_events_vs_single'):.2f}x (goal >= 0.4x)")
    print(f"  graph (events) / ring (single): {med('ratio_events_vs_ring_single'):.2f}x (goal >= 0.8x)")
    print(f"  graph (events) / ping-pong (events): {med('ratio_events_vs_events'):.2f}x")
    print(f"  graph (single) / ping-pong (single): {med('ratio_single_vs_single'):.2f}x")
    print(f"  graph (composed) / ping-pong (single): {med('ratio_composed_vs_single'):.2f}x (goal >= 0.5x)")
    if args.peer:
        for kind in ("events", "composed"):
            print(f"  graph ({kind}) / {args.peer_ref}'s: {med(f'ratio_{kind}_vs_peer'):.2f}x")
    if args.out:
        append_rows(args.out, rows)


if __name__ == "__main__":
    sys.exit(main())
