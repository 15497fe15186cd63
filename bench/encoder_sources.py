"""encoder_node for a fleet: per-step latency of one encoder serving N robots against N encoders, one each.

For N in ``--sources`` (default 1, 4, 16) this script plays N bridges (one in-process node: per robot an
episode_start, then observation(e, t) and, once representation(e, t) is back, observation(e, t + 1), all N
robots at once) against two deployments in turn, the shipped Push checkpoint in both:

- one: a single encoder_node process with ``namespaces`` set to the N robots';
- each: N encoder_node processes, one in each robot's namespace (the peer).

A step's latency is the time from publishing the observation to receiving its representation
(CLOCK_MONOTONIC, both in this process); the first ``--warmup`` episodes of each robot are left out. The
machine is shared, so ``--rounds`` repeats both deployments in turn at each N and the figures are the
medians over rounds of each round's p50 and p99; the ratio one / each is taken within a round.

Usage: python bench/encoder_sources.py [--sources 1 4 16] [--episodes 12] [--rounds 2]
                                       [--out results/bench_encoder_sources.csv]
"""
import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from results_csv import append_rows  # bench/, this script's folder

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
DOMAIN = 231
DEPLOYMENTS = ("one", "each")


def start_encoders(deployment: str, robots: list[str], env: dict, log) -> list[subprocess.Popen]:
    def encoder(ns: str, extra: list[str]) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-m", "mpr_ros.nodes.encoder_node", "--ros-args", "-r",
                                 f"__ns:={ns}", *extra], cwd=REPO, env=env, stdout=log,
                                stderr=subprocess.STDOUT)
    if deployment == "one":
        return [encoder(robots[0].rsplit("/", 1)[0], ["-p", f"namespaces:=[{','.join(robots)}]"])]
    return [encoder(ns, []) for ns in robots]


def measure(deployment: str, n: int, episodes: int, warmup: int, tag: str, env: dict, log) -> np.ndarray:
    """Latencies (us) of every step after the warm-up, of every robot, with ``deployment`` serving n."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    from msg_bridge.contract import EPISODE_END, EPISODE_START, episode_event, pack_step, unpack_step
    from msg_bridge.qos import EVENT_QOS, STEP_QOS
    from mpr_ros.envs import env_spec

    spec = env_spec("push")
    T = spec.episode_length
    robots = [f"/bench_encoder_sources/{tag}/robot{i}" for i in range(1, n + 1)]
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(episodes, T + 1, len(spec.obs_labels)))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    node = rclpy.create_node("bench_bridges", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    procs = start_encoders(deployment, robots, env, log)
    sent: dict[tuple[int, int, int], float] = {}
    latencies: list[float] = []
    done = [0]
    obs_pubs = [node.create_publisher(Float64MultiArray, f"{ns}/observation", STEP_QOS) for ns in robots]
    ev_pubs = [node.create_publisher(DiagnosticStatus, f"{ns}/episode", EVENT_QOS) for ns in robots]

    def send(i: int, e: int, t: int) -> None:
        if t == 0:
            ev_pubs[i].publish(episode_event(EPISODE_START, e, "d=0.1", "push", T, source=robots[i]))
        sent[(i, e, t)] = time.monotonic()
        obs_pubs[i].publish(pack_step(e, t, spec.obs_labels, obs[e, t]))

    def on_representation(i: int):
        def on(msg):
            now = time.monotonic()
            s = unpack_step(msg)
            if s.episode >= warmup:
                latencies.append(now - sent[(i, s.episode, s.step)])
            if s.step < T:
                send(i, s.episode, s.step + 1)
                return
            ev_pubs[i].publish(episode_event(EPISODE_END, s.episode, "d=0.1", "push", T, 0.0, T,
                                             source=robots[i]))
            if s.episode + 1 < episodes:
                send(i, s.episode + 1, 0)
            else:
                done[0] += 1
        return on

    subs = [node.create_subscription(Float64MultiArray, f"{ns}/representation", on_representation(i),
                                     STEP_QOS) for i, ns in enumerate(robots)]
    try:
        deadline = time.monotonic() + 180
        while not (all(p.get_subscription_count() >= 1 for p in obs_pubs + ev_pubs)
                   and all(s.get_publisher_count() >= 1 for s in subs)):
            if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                raise RuntimeError(f"{deployment} x {n}: the encoders did not come up (see the log)")
            executor.spin_once(timeout_sec=0.05)
        time.sleep(1.0)  # matched both ways: the encoders' side of discovery as well
        for i in range(n):
            send(i, 0, 0)
        deadline = time.monotonic() + 60 + 0.1 * n * episodes * T
        while done[0] < n:
            if time.monotonic() > deadline:
                raise RuntimeError(f"{deployment} x {n}: {done[0]} of {n} robots finished in time")
            executor.spin_once(timeout_sec=0.05)
    finally:
        for p in procs:
            p.terminate()
        for p in procs:  # a busy machine can take long to stop one
            try:
                p.wait(timeout=120)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return np.asarray(latencies) * 1e6


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sources", type=int, nargs="+", default=[1, 4, 16])
    p.add_argument("--episodes", type=int, default=12, help="episodes per robot (of 26 steps)")
    p.add_argument("--warmup", type=int, default=2, help="first episodes of each robot left out")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--out", type=Path, help="append the figures to this CSV")
    p.add_argument("--log", type=Path, default=Path("/tmp/bench_encoder_sources.log"),
                   help="the encoder processes' output")
    args = p.parse_args(argv)
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    rows = []
    with open(args.log, "w") as log:
        for n in args.sources:
            per_round = []
            for r in range(args.rounds):
                lat = {d: measure(d, n, args.episodes, args.warmup, f"{d}{n}r{r}", env, log)
                       for d in DEPLOYMENTS}
                per_round.append({f"{d}_{q}_us": float(np.percentile(lat[d], q)) for d in DEPLOYMENTS
                                  for q in (50, 99)} | {"steps": min(len(v) for v in lat.values())})
                print(f"N = {n:2d} round {r}: " + ", ".join(
                    f"{d} p50 {per_round[-1][f'{d}_50_us']:7.0f} us p99 {per_round[-1][f'{d}_99_us']:7.0f} us"
                    for d in DEPLOYMENTS), flush=True)

            def med(key):
                return statistics.median(x[key] for x in per_round)
            row = {"sources": n, "rounds": args.rounds, "steps_per_round": per_round[0]["steps"],
                   "one_p50_us": med("one_50_us"), "one_p99_us": med("one_99_us"),
                   "each_p50_us": med("each_50_us"), "each_p99_us": med("each_99_us"),
                   "ratio_p50": statistics.median(x["one_50_us"] / x["each_50_us"] for x in per_round),
                   "ratio_p99": statistics.median(x["one_99_us"] / x["each_99_us"] for x in per_round),
                   "cpus": os.cpu_count(),
                   "command": "python bench/encoder_sources.py --episodes {} --rounds {}".format(
                       args.episodes, args.rounds)}
            rows.append(row)
            print(f"N = {n:2d}: one encoder p50 {row['one_p50_us']:.0f} us p99 {row['one_p99_us']:.0f} us; "
                  f"{n} encoders p50 {row['each_p50_us']:.0f} us p99 {row['each_p99_us']:.0f} us; "
                  f"one / each: p50 {row['ratio_p50']:.2f}, p99 {row['ratio_p99']:.2f}", flush=True)
    if args.out:
        append_rows(args.out, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
