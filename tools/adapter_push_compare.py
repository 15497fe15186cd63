"""phi fitted from Push played through robot topics (Odometry/Twist, adapter) against phi fitted from the
native Push bag, over fit seeds (issue 12, part 6).

    python tools/adapter_push_compare.py --seeds 0-9          # writes results/adapter_push/, resumes

Sources (one row per source and fit seed): ``native``, ``robot``, and two controls: ``direct`` (the robot's
episodes written straight in the contract layout, no typed topics: what the adapter changes) and
``robot_resampled`` (robot data of another seed, 100 + the fit seed: how much 200 other episodes move the
figures, the margin a different recording brings).

Robot data: tools/push_robot.py plays 200 episodes (seed 1, the training defenders drawn uniformly,
uniformly random ego: what bags/push_sampling holds) as typed topics into a bag; ``adapter_node convert
--config config/push_robot.yaml`` turns it into a contract bag. Native data: bags/push_sampling (200 episodes,
recorded by mpr_graph --epsilon 1 --seed 1). For each fit seed and each source: ``trainer_node --bags BAG
--seed S`` (fit_from_bags from the shipped checkpoint, 20 epochs), then the readout in process
(test/readouts.py's push_readout_stats with seed S, as tools/push_readouts.py): balanced accuracy over the
training defenders and the d = 0.5 episodes read as d = 0.3 or d = 0.75.

Writes results/adapter_push/rows.csv (one row per source and seed; rows already there are kept, so a run
resumes), config.json (settings, the conversion's counters) and summary.json (mean and std per source).
"""
from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "test")]

OUT = REPO / "results" / "adapter_push"
NATIVE = REPO / "bags" / "push_sampling"
CONFIG = REPO / "config" / "push_robot.yaml"
RESAMPLED_SEED = 100
FIELDS = ["source", "seed", "episodes", "epochs", "correlation_before", "correlation_after",
          "balanced_accuracy", "neighbour_readouts", "readout_episodes", "fit_s"]


def seeds_of(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def robot_bag(work: Path, episodes: int, data_seed: int) -> tuple[Path, dict]:
    from msg_bridge.adapter import convert_bag
    from mpr_ros.nodes.adapter_node import load

    work.mkdir(parents=True, exist_ok=True)
    typed = work / "typed"
    subprocess.run([sys.executable, str(REPO / "tools" / "push_robot.py"), "bag", "--episodes", str(episodes),
                    "--seed", str(data_seed), "--out", str(typed)], check=True, stdout=subprocess.DEVNULL)
    config, _ = load(str(CONFIG))
    report = convert_bag(config, typed, work / "contract")
    return work / "contract", report


def direct_bag(work: Path, episodes: int, data_seed: int) -> Path:
    """The same played episodes written straight in the contract layout, as simulator_bridge publishes them
    (no typed topics, no adapter): the control that isolates what the adapter changes."""
    from msg_bridge.bag import BagWriter
    from msg_bridge.contract import EPISODE_END, EPISODE_START, TOPIC_TYPES, episode_event, pack_step
    from mpr_ros.envs import env_spec
    from push_robot import play

    spec = env_spec("push")
    out = work / "direct"
    stamp = 1
    with BagWriter(out) as w:
        ch = {r: w.add_topic(f"/mpr/{r}", TOPIC_TYPES[r]) for r in ("observation", "joint_action", "reward",
                                                                    "episode")}
        for e, ep in enumerate(play(episodes, data_seed)):
            T = len(ep.ego_actions)
            msgs = [("episode", episode_event(EPISODE_START, e, ep.label, "push", T)),
                    ("observation", pack_step(e, 0, spec.obs_labels, ep.ego_obs[0]))]
            for t in range(T):
                msgs += [("observation", pack_step(e, t + 1, spec.obs_labels, ep.ego_obs[t + 1])),
                         ("joint_action", pack_step(e, t, spec.joint_action_labels,
                                                    [ep.ego_actions[t], ep.opponent_actions[t]])),
                         ("reward", pack_step(e, t, ("reward",), [ep.rewards[t]]))]
            msgs.append(("episode", episode_event(EPISODE_END, e, ep.label, "push", T,
                                                  ret=float(ep.rewards.sum()), steps=T)))
            for role, msg in msgs:
                w.write_message(ch[role], msg, log_time=stamp, publish_time=stamp)
                stamp += 1
    return out


def one(source: str, bag: Path, seed: int, epochs: int, readout_episodes: int, work: Path) -> dict:
    import torch

    from mpr_ros.checkpoint import load_checkpoint
    from mpr_ros.fit import FitConfig
    from mpr_ros.nodes.bag_training import fit_from_bags
    from mpr_ros.policy import SHIPPED_CHECKPOINT, load_learner
    from readouts import push_readout_stats

    torch.set_num_threads(1)
    out = work / f"{source}_{seed}.safetensors"
    report = fit_from_bags([bag], out, FitConfig(epochs=epochs, seed=seed), start=load_checkpoint(
        SHIPPED_CHECKPOINT), env="push", overwrite=True, log=lambda line: None)
    learner, meta = load_learner(out)
    stats = push_readout_stats(learner, meta, seed, readout_episodes)
    return {"source": source, "seed": seed, "episodes": sum(b["episodes"] for b in report["bags"]),
            "epochs": epochs, "correlation_before": round(report["correlations"][0], 4),
            "correlation_after": round(report["correlations"][-1], 4),
            "balanced_accuracy": round(stats["balanced_accuracy"], 4),
            "neighbour_readouts": stats["neighbour_readouts"], "readout_episodes": readout_episodes,
            "fit_s": round(report["fit_s"], 1)}


def summarize(rows: list[dict]) -> dict:
    out = {}
    for source in sorted({r["source"] for r in rows}):
        mine = [r for r in rows if r["source"] == source]
        out[source] = {"seeds": sorted(int(r["seed"]) for r in mine)}
        for key in ("correlation_before", "correlation_after", "balanced_accuracy", "neighbour_readouts"):
            values = np.array([float(r[key]) for r in mine])
            std = float(values.std(ddof=1)) if len(values) > 1 else 0.0
            out[source][key] = {"mean": round(float(values.mean()), 4), "std": round(std, 4)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--episodes", type=int, default=200, help="robot episodes (the native bag holds 200)")
    ap.add_argument("--data-seed", type=int, default=1, help="push_robot.py's seed (the native bag's: 1)")
    ap.add_argument("--readout-episodes", type=int, default=100)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows_path = args.out / "rows.csv"
    rows = list(csv.DictReader(rows_path.open())) if rows_path.exists() else []
    done = {(r["source"], int(r["seed"])) for r in rows}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        bag, conversion = robot_bag(work, args.episodes, args.data_seed)
        config = {"command": " ".join(["python", "tools/adapter_push_compare.py", *(argv or sys.argv[1:])]),
                  "native_bag": str(NATIVE.relative_to(REPO)),
                  "adapter_config": str(CONFIG.relative_to(REPO)),
                  "robot_episodes": args.episodes, "robot_data_seed": args.data_seed, "epochs": args.epochs,
                  "readout_episodes": args.readout_episodes, "start": "the shipped checkpoint",
                  "conversion": {k: v for k, v in conversion.items() if k in ("counters", "drops")}}
        (args.out / "config.json").write_text(json.dumps(config, indent=1) + "\n")
        direct = direct_bag(work, args.episodes, args.data_seed)
        for seed in seeds_of(args.seeds):
            for source in ("native", "robot", "direct", "robot_resampled"):
                if (source, seed) in done:
                    continue
                if source == "robot_resampled":  # other episodes (data seed 100 + seed): the data's spread
                    path, _ = robot_bag(work / f"resampled_{seed}", args.episodes, RESAMPLED_SEED + seed)
                else:
                    path = {"native": NATIVE, "robot": bag, "direct": direct}[source]
                row = one(source, path, seed, args.epochs, args.readout_episodes, work)
                rows.append(row)
                print(json.dumps(row), flush=True)
                with rows_path.open("w", newline="") as f:
                    w = csv.DictWriter(f, fieldnames=FIELDS)
                    w.writeheader()
                    w.writerows(rows)
    summary = summarize(rows)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
