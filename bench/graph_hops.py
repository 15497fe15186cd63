"""Where a lockstep step's time goes: per-hop latencies of the graph, from the nodes' CLOCK_MONOTONIC notes.

The launcher (mpr_ros.nodes.launch, no monitor, Push) runs simulator_bridge, encoder_node and agent_node with
``MPR_TRACE`` set (mpr_ros.nodes.trace), once as separate processes and once composed (encoder and agent in
one process). Each node notes each step's hand-offs; joined by (episode, step), one step is

    bridge obs_out -> encoder obs_in -> encoder rep_out -> agent rep_in -> agent action_out
    -> bridge action_in -> bridge stepped -> bridge obs_out of the next step

and the agent's own copy of the observation (bridge obs_out -> agent obs_in) runs beside the first hops. The
table gives each hop's p50 and p99 in us over the steps after ``--warmup`` episodes, and the step's whole
cycle (obs_out to the next obs_out) for comparison with bench/graph_steps.py's rates. Hops between processes
are DDS delivery plus the executor's wake-up and dispatch and the message's deserialization; hops inside a
node are its own work (reading the message, phi or the Q-network, packing).

Usage: python bench/graph_hops.py [--episodes 60] [--warmup 2] [--out results/bench_graph_hops.csv]
"""
import argparse
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

from results_csv import append_rows, cpu_times, steal_percent  # bench/, this script's folder

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from mpr_ros.nodes.trace import ENV, hop_table, read_notes  # noqa: E402

VARIANTS = {"separate": [], "composed": ["--compose"]}


def run_graph(variant: str, episodes: int, folder: Path) -> None:
    env = dict(os.environ)
    env[ENV] = str(folder)
    paths = [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x]
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + paths)
    launcher = subprocess.run([sys.executable, "-m", "mpr_ros.nodes.launch", "--episodes", str(episodes),
                               "--ns", f"/hops_{variant}", "--no-monitor", "--opponents", "train"]
                              + VARIANTS[variant], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    if launcher.returncode != 0:
        raise RuntimeError(f"graph run failed: exit {launcher.returncode}\n{launcher.stdout[-2000:]}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=60, help="graph episodes per run (25 steps each)")
    p.add_argument("--warmup", type=int, default=2, help="episodes left out (the processes' first calls)")
    p.add_argument("--variants", default=",".join(VARIANTS), help="comma list of " + ", ".join(VARIANTS))
    p.add_argument("--label", default="", help="a name for this code path in the CSV (e.g. a commit)")
    p.add_argument("--out", type=Path, help="append one row per variant and hop to this CSV")
    args = p.parse_args(argv)
    if args.episodes <= args.warmup:
        p.error("--episodes must exceed --warmup")
    rows = []
    load = os.getloadavg()[0]
    for variant in args.variants.split(","):
        with tempfile.TemporaryDirectory(prefix="mpr-hops-") as tmp:
            before = cpu_times()
            run_graph(variant, args.episodes, Path(tmp))
            steal = steal_percent(before, cpu_times())
            table = hop_table(read_notes(Path(tmp)), args.warmup)
        print(f"\n{variant} ({table[0]['steps']} steps, {steal}% of the CPU time stolen by the host):")
        for row in table:
            print(f"  {row['hop']:32s} p50 {row['p50_us']:8.1f} us   p99 {row['p99_us']:8.1f} us")
            rows.append({"label": args.label, "variant": variant, **row, "load_1min": round(load, 2),
                         "steal_pct": steal,
                         "python": platform.python_version()})
    if args.out:
        append_rows(args.out, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
