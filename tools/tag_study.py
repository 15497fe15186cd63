"""mpe2 simple_tag_v3 through the whole graph, for discrete and continuous actions (issue 12, part 6).

    python tools/tag_study.py --seeds 0-9                       # both kinds, writes results/tag_study/
    python tools/tag_study.py --seeds 0-4 --kinds continuous    # one kind; rows already written are kept
    python tools/tag_study.py --summary-only                    # summary.csv / summary.md from the rows

Per (kind, seed), every step a separate process over DDS on --domain (localhost discovery):

1. ``mpr_graph --env pettingzoo --factory mpe2.simple_tag_v3:parallel_env --ego agent_0 --opponent
   adversary_0 --others Circle --policy FleeEgo --record BAG``: a bag against the four training opponents
   (Chase, Guard, Flee, RandomWalk, one drawn per episode) and a bag against the held-out Stalk.
2. ``trainer_node --bags TRAIN_BAG HELD_BAG --fresh --opponents Chase,Guard,Flee,RandomWalk``: phi fitted
   offline from the bags' spec (LSTM/dqn for discrete, GRU/ppo for continuous); its report gives the rank
   correlation of representation distances with d2 before and after, and the offline readout of the
   held-out episodes.
3. ``mpr_graph --checkpoint PHI --policy FleeEgo`` against all five opponents: encoder_node runs live on the
   fitted, representation-only checkpoint; the launcher's per-episode majority readout (its monitor's
   lines) gives which training opponent Stalk reads as, and the confusion table over the training ones.

From the bags (not from an in-process run) the row also holds each opponent's mean distance to the good
agent (the ego sees adversary_0's relative position as obs_8, obs_9) and d2 from Stalk's joint actions to
each training opponent's (the spec's own estimator), the two reasons the readout should be what it is.

One row per (kind, seed) is appended to ``<out>/<kind>.csv`` as soon as it is done (resumable: rows present
are skipped; ``config.json`` must match the run's settings), and ``summary.csv`` / ``summary.md`` are
recomputed from the rows (``summarize``). Bags and checkpoints stay under --work.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import re
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mpr_ros.envs import tag_opponents as tag  # noqa: E402

FACTORY = "mpe2.simple_tag_v3:parallel_env"
KINDS = {"discrete": "", "continuous": '{"continuous_actions": true}'}
TRAIN = tuple(p.partition(":")[2] for p in tag.TRAIN)
HELD = tag.HELD_OUT.partition(":")[2]
LABELS = TRAIN + (HELD,)
READOUTS = TRAIN + ("unknown", "none")
"""What an episode can read as: a training label, the encoder's "unknown", or none (no readings came)."""
ADVERSARY_0_REL = (8, 9)
"""obs indices of adversary_0's position relative to the good agent in the good agent's observation."""
NO_NOVELTY = 1e9
MONITOR_LINE = re.compile(r"\[monitor\] episode (\d+) vs (\S+): return (\S+?)(?: \([^)]*\))?, "
                          r"(?:nearest known opponent (\S+) \((\d+)/(\d+) of|no nearest-opponent readings)")


def parse_seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def parse_readouts(text: str) -> list[dict]:
    """The monitor's per-episode lines of an mpr_graph run: episode, opponent, readout ('none' when the
    encoder sent no reading for the episode), votes, window."""
    rows = []
    for m in MONITOR_LINE.finditer(text):
        rows.append({"episode": int(m[1]), "opponent": m[2], "return": float(m[3]),
                     "readout": m[4] or "none", "votes": int(m[5] or 0), "window": int(m[6] or 0)})
    return rows


def balanced_accuracy(confusion: dict[str, Counter]) -> float:
    recalls = [c[true] / sum(c.values()) for true, c in confusion.items() if sum(c.values())]
    return float(np.mean(recalls)) if recalls else float("nan")


class Graph:
    """Runs the package's commands as subprocesses on one ROS domain, each logged to a file."""

    def __init__(self, domain: int, log_dir: Path):
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                        PYTHONUNBUFFERED="1")
        self.log_dir = log_dir
        self.params = log_dir / "graph.yaml"
        self.params.write_text(readout_params())

    def run(self, name: str, cmd: list[str], timeout: float) -> str:
        log = self.log_dir / f"{name}.log"
        with open(log, "w") as f:
            proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=self.env, cwd=REPO,
                                  timeout=timeout)
        text = log.read_text()
        if proc.returncode != 0:
            raise RuntimeError(f"{name} exited with code {proc.returncode}; last lines of {log}:\n"
                               + "\n".join(text.splitlines()[-15:]))
        return text

    def mpr_graph(self, name: str, kind: str, opponents: tuple[str, ...], seed: int, episodes: int,
                  extra: list[str], timeout: float) -> str:
        cmd = [sys.executable, "-m", "mpr_ros.nodes.launch", "--env", "pettingzoo", "--factory", FACTORY,
               "--ego", "agent_0", "--opponent", "adversary_0", "--others", tag.OTHERS,
               "--policy", f"{tag.MODULE}:FleeEgo", "--opponents", ",".join(opponents),
               "--seed", str(seed), "--episodes", str(episodes), "--ns", "/tag",
               "--params-file", str(self.params), *extra]
        if KINDS[kind]:
            cmd += ["--env-kwargs", KINDS[kind]]
        return self.run(name, cmd, timeout)


def readout_params() -> str:
    """The package's graph.yaml with encoder_node's novelty threshold out of reach: the question is which
    training opponent an episode reads as, and the default threshold (the largest d2 between training
    opponents) is below every representation distance of a phi fitted to the small sliced-Wasserstein d2 of
    the continuous env, so every reading would be "unknown"."""
    text = (REPO / "config" / "graph.yaml").read_text()
    line = "    novelty_threshold: 0.0"
    if line not in text:
        raise RuntimeError(f"config/graph.yaml has no line {line.strip()!r} to raise")
    return text.replace(line, f"    novelty_threshold: {NO_NOVELTY:g}")


def bag_figures(train_bag: Path, held_bag: Path) -> dict:
    """Mean distance of adversary_0 to the good agent per opponent, and d2 from Stalk to each training
    opponent, from the two bags' episodes (the spec they carry, as the trainer reads it)."""
    from msg_bridge.bag import load_episodes
    from mpr_ros.envs import resolve_spec
    from mpr_ros.fit import FitConfig, action_sizes, estimate_d2
    from mpr_ros.nodes.bag_training import bag_specs
    from mpr_ros.offline import choose_spec

    groups, unreadable = bag_specs([train_bag, held_bag])
    if unreadable:
        raise RuntimeError(f"unreadable bags: {unreadable}")
    spec = resolve_spec(choose_spec(groups, None)[0].spec)
    found = load_episodes([train_bag, held_bag], env=spec.name, obs_labels=spec.obs_labels,
                          joint_action_labels=spec.joint_action_labels, action_sizes=action_sizes(spec))
    if found.failures:
        raise RuntimeError(f"bags failed: {found.failures}")
    episodes = found.episodes
    out = {}
    for label in LABELS:
        rel = np.concatenate([e.obs[:, list(ADVERSARY_0_REL)] for e in episodes if e.label == label])
        out[f"dist_{label}"] = round(float(np.mean(np.hypot(rel[:, 0], rel[:, 1]))), 4)
    _, d2 = estimate_d2(episodes, list(LABELS), FitConfig(), spec=spec)
    for i, label in enumerate(TRAIN):
        out[f"d2_{HELD}_{label}"] = round(float(d2[len(TRAIN), i]), 5)
    out["d2_nearest"] = TRAIN[int(np.argmin(d2[len(TRAIN), :len(TRAIN)]))]
    out["learner"] = spec.learner
    return out


def _direction_index(actions: np.ndarray) -> np.ndarray:
    """mpe2's continuous actions [none, -x, +x, -y, +y] as the discrete action of the same direction (the
    axis of the larger component of u = (a2 - a1, a4 - a3), as tag_opponents.action does; 0 for no move)."""
    u = np.stack([actions[:, 2] - actions[:, 1], actions[:, 4] - actions[:, 3]], axis=1)
    axis = np.abs(u).argmax(axis=1)
    positive = np.take_along_axis(u, axis[:, None], axis=1)[:, 0] > 0
    return np.where(np.abs(u).max(axis=1) < 1e-6, 0, 1 + 2 * axis + positive)


def d2_probe(run_dir: Path) -> dict:
    """For a continuous run's bags: d2 between all five opponents by the spec's estimator (sliced
    Wasserstein over the pooled (a, a_o) samples), by the same on the opponent's actions alone, and by
    symmetric KL over joint-action tables of the same actions turned into mpe2's discrete directions; and
    the spec's estimator between the two halves of each opponent's own episodes (its noise floor)."""
    from msg_bridge.bag import load_episodes
    from mpr_ros.distance import joint_action_table, kl_d2_matrix, random_projections, sw_d2_matrix
    from mpr_ros.envs import Box, resolve_spec
    from mpr_ros.fit import FitConfig, action_sizes, sample_scale
    from mpr_ros.nodes.bag_training import bag_specs
    from mpr_ros.offline import choose_spec

    bags = [run_dir / "train_bag", run_dir / "held_bag"]
    spec = resolve_spec(choose_spec(bag_specs(bags)[0], None)[0].spec)
    if not isinstance(spec.action_space, Box):
        raise ValueError(f"{run_dir} is not a continuous run (ego {spec.action_space})")
    episodes = load_episodes(bags, env=spec.name, obs_labels=spec.obs_labels,
                             joint_action_labels=spec.joint_action_labels,
                             action_sizes=action_sizes(spec)).episodes
    n = action_sizes(spec)[0]
    samples = [np.concatenate([np.concatenate([e.actions, e.opponent_actions], axis=1) for e in episodes
                               if e.label == label]) for label in LABELS]
    config = FitConfig()
    rng = np.random.default_rng(config.seed)
    joint = sw_d2_matrix(samples, random_projections(samples[0].shape[1], config.num_projections, rng),
                         sample_scale(spec))
    opponent = sw_d2_matrix([x[:, n:] for x in samples],
                            random_projections(samples[0].shape[1] - n, config.num_projections, rng))
    tables = np.stack([joint_action_table(_direction_index(x[:, :n]), _direction_index(x[:, n:]),
                                          tag.NUM_ACTIONS, tag.NUM_ACTIONS) for x in samples])
    kl = kl_d2_matrix(tables, config.pseudo_count)
    # the estimator's noise floor: each opponent's episodes against themselves, first half against second
    halves = []
    for label in LABELS:
        mine = [np.concatenate([e.actions, e.opponent_actions], axis=1) for e in episodes if e.label == label]
        half = len(mine) // 2
        halves.append(float(sw_d2_matrix([np.concatenate(mine[:half]), np.concatenate(mine[half:])],
                                         random_projections(samples[0].shape[1], config.num_projections, rng),
                                         sample_scale(spec))[0, 1]))
    matrices = {"sw_joint": joint, "sw_opponent": opponent, "kl_directions": kl}
    return {"labels": list(LABELS), **{name: np.round(m, 4).tolist() for name, m in matrices.items()},
            "sw_joint_half_vs_half": [round(x, 4) for x in halves]}


def one_run(kind: str, seed: int, cfg: dict, work: Path, domain: int) -> dict:
    t0 = time.monotonic()
    run_dir = work / f"{kind}_seed{seed}"
    if run_dir.exists():  # a run interrupted half-way: its bags are never written over, so start it again
        for p in sorted(run_dir.rglob("*"), reverse=True):
            p.unlink() if p.is_file() or p.is_symlink() else p.rmdir()
    run_dir.mkdir(parents=True)
    g = Graph(domain, run_dir)
    timeout = cfg["timeout_s"]
    train_bag, held_bag, phi = run_dir / "train_bag", run_dir / "held_bag", run_dir / "phi.safetensors"
    # distinct graph seeds: the held-out bag and the readout run never replay the training episodes
    g.mpr_graph("record_train", kind, tag.TRAIN, 3 * seed, cfg["train_episodes"],
                ["--record", str(train_bag)], timeout)
    g.mpr_graph("record_held", kind, (tag.HELD_OUT,), 3 * seed + 1, cfg["held_episodes"],
                ["--record", str(held_bag)], timeout)
    g.run("trainer", [sys.executable, "-m", "mpr_ros.nodes.trainer_node", "--bags", str(train_bag),
                      str(held_bag), "--output", str(phi), "--fresh", "--opponents", ",".join(TRAIN),
                      "--epochs", str(cfg["epochs"]), "--seed", str(seed)], timeout)
    report = json.loads(phi.with_suffix(".json").read_text())
    text = g.mpr_graph("readout", kind, tag.TRAIN + (tag.HELD_OUT,), 3 * seed + 2, cfg["readout_episodes"],
                       ["--checkpoint", str(phi)], timeout)
    episodes = parse_readouts(text)
    if len(episodes) != cfg["readout_episodes"]:
        raise RuntimeError(f"the readout run printed {len(episodes)} episode lines, expected "
                           f"{cfg['readout_episodes']}; see {run_dir / 'readout.log'}")
    confusion = {label: Counter() for label in LABELS}
    for e in episodes:
        confusion[e["opponent"]][e["readout"]] += 1
    held = confusion[HELD]
    offline = Counter(report["held_out_nearest"].get(HELD, {}))
    row = {"kind": kind, "seed": seed, "learner": "", "train_episodes": report["bags"][0]["episodes"],
           "held_episodes": report["bags"][1]["episodes"], "epochs": cfg["epochs"],
           "corr_before": round(report["correlations"][0], 4),
           "corr_after": round(report["correlations"][-1], 4),
           "fit_s": round(report["fit_s"], 1), "held_live_episodes": sum(held.values()),
           **{f"held_live_{r}": held[r] for r in READOUTS},
           "held_live_majority": held.most_common(1)[0][0] if held else "none",
           **{f"held_offline_{r}": offline[r] for r in TRAIN},
           "held_offline_majority": offline.most_common(1)[0][0] if offline else "none",
           "train_live_balanced_accuracy": round(balanced_accuracy({k: confusion[k] for k in TRAIN}), 4),
           "train_confusion": json.dumps({k: dict(confusion[k]) for k in TRAIN}, sort_keys=True)}
    row.update(bag_figures(train_bag, held_bag))
    row["wall_s"] = round(time.monotonic() - t0, 1)
    return row


# --- rows, summary --------------------------------------------------------------------------------------


def read_rows(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def append_row(path: Path, row: dict) -> None:
    new = not path.is_file()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow(row)
        f.flush()
        os.fsync(f.fileno())


def _stats(values: list[float]) -> dict:
    a = np.asarray(values, dtype=np.float64)
    return {"mean": round(float(a.mean()), 4), "std": round(float(a.std(ddof=1)) if a.size > 1 else 0.0, 4),
            "min": round(float(a.min()), 4), "max": round(float(a.max()), 4)}


NUMERIC = ("corr_before", "corr_after", "train_live_balanced_accuracy",
           *(f"dist_{label}" for label in LABELS), *(f"d2_{HELD}_{label}" for label in TRAIN))


def summarize(out: Path) -> list[dict]:
    """summary.csv and summary.md of ``out`` recomputed from its per-kind rows (``<kind>.csv``); returns the
    summary rows: per kind, mean/std/min/max over seeds of each NUMERIC column, and the held-out readout
    counts (live and offline, summed over seeds) with how many seeds' majority each training label was."""
    summary = []
    md = ["# simple_tag_v3: held-out opponent readout (tools/tag_study.py)", ""]
    for kind in KINDS:
        rows = read_rows(out / f"{kind}.csv")
        if not rows:
            continue
        base = {"kind": kind, "seeds": len(rows)}
        for col in NUMERIC:
            summary.append({**base, "figure": col, **_stats([float(r[col]) for r in rows])})
        for r in READOUTS:
            summary.append({**base, "figure": f"held_live_{r}",
                            "total": sum(int(x[f"held_live_{r}"]) for x in rows),
                            "majority_seeds": sum(x["held_live_majority"] == r for x in rows)})
        for r in TRAIN:
            summary.append({**base, "figure": f"held_offline_{r}",
                            "total": sum(int(x[f"held_offline_{r}"]) for x in rows),
                            "majority_seeds": sum(x["held_offline_majority"] == r for x in rows)})
        summary.append({**base, "figure": "d2_nearest",
                        **{f"seeds_{t}": sum(x["d2_nearest"] == t for x in rows) for t in TRAIN}})
        md += _markdown(kind, rows, summary)
    fields = list(dict.fromkeys(k for s in summary for k in s))
    # one run per kind may write these at the same time: each writes whole files and renames them in place
    tmp = out / f".summary.csv.{os.getpid()}"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(summary)
    tmp.replace(out / "summary.csv")
    tmp = out / f".summary.md.{os.getpid()}"
    tmp.write_text("\n".join(md) + "\n")
    tmp.replace(out / "summary.md")
    return summary


def _markdown(kind: str, rows: list[dict], summary: list[dict]) -> list[str]:
    stats = {s["figure"]: s for s in summary if s["kind"] == kind and "mean" in s}

    def ms(col: str) -> str:
        s = stats[col]
        return f"{s['mean']:.3f} +- {s['std']:.3f} [{s['min']:.3f}, {s['max']:.3f}]"

    live = Counter({r: sum(int(x[f"held_live_{r}"]) for x in rows) for r in READOUTS})
    offline = Counter({r: sum(int(x[f"held_offline_{r}"]) for x in rows) for r in TRAIN})
    n_live, n_off = sum(live.values()), sum(offline.values())
    lines = [f"## {kind} ({rows[0]['learner']}, {len(rows)} seeds: {', '.join(x['seed'] for x in rows)})", "",
             "| figure | mean +- std [min, max] over seeds |", "|---|---|",
             f"| rank correlation with d2, before | {ms('corr_before')} |",
             f"| rank correlation with d2, after | {ms('corr_after')} |",
             f"| live balanced accuracy on the training opponents (chance 0.25) | "
             f"{ms('train_live_balanced_accuracy')} |"]
    lines += [f"| mean distance to the good agent, {label} | {ms(f'dist_{label}')} |" for label in LABELS]
    lines += [f"| d2({HELD}, {label}) | {ms(f'd2_{HELD}_{label}')} |" for label in TRAIN]
    lines += ["", f"{HELD} read as (episodes summed over seeds; seeds whose majority it is):", "",
              "| training opponent | live (encoder_node) | offline (trainer report) | nearest in d2 |",
              "|---|---|---|---|"]
    for r in READOUTS:
        if r in TRAIN or live[r]:
            seeds = {c: sum(x[c] == r for x in rows)
                     for c in ("held_live_majority", "held_offline_majority", "d2_nearest")}
            lines.append(f"| {r} | {live[r]}/{n_live} ({seeds['held_live_majority']}) | "
                         + (f"{offline[r]}/{n_off} ({seeds['held_offline_majority']}) | "
                            f"{seeds['d2_nearest']} seeds |" if r in TRAIN else "- | - |"))
    confusion = {t: Counter() for t in TRAIN}
    for x in rows:
        for t, c in json.loads(x["train_confusion"]).items():
            confusion[t].update(c)
    cols = [r for r in READOUTS if r in TRAIN or any(confusion[t][r] for t in TRAIN)]
    lines += ["", "Live confusion over the training opponents (rows: true, columns: readout; summed over "
              "seeds):",
              "", "| true | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    lines += [f"| {t} | " + " | ".join(str(confusion[t][r]) for r in cols) + " |" for t in TRAIN]
    return lines + [""]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0-9", help="seeds: 0-9, or 0,3,5 (default 0-9)")
    ap.add_argument("--kinds", default="discrete,continuous")
    ap.add_argument("--out", type=Path, default=REPO / "results" / "tag_study")
    ap.add_argument("--work", type=Path, default=Path("/tmp/tag_study_work"),
                    help="bags, checkpoints, logs (default /tmp/tag_study_work)")
    ap.add_argument("--train-episodes", type=int, default=200)
    ap.add_argument("--held-episodes", type=int, default=40)
    ap.add_argument("--readout-episodes", type=int, default=100, help="live, all five opponents drawn")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--domain", type=int, default=220, help="ROS_DOMAIN_ID of the graphs (default 220)")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per command")
    ap.add_argument("--summary-only", action="store_true")
    ap.add_argument("--d2-probe", type=Path, metavar="RUN_DIR",
                    help="print d2_probe of a continuous run's bags (--work/continuous_seedN) and exit")
    args = ap.parse_args(argv)
    if args.d2_probe:
        print(json.dumps(d2_probe(args.d2_probe)))
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    if args.summary_only:
        summarize(args.out)
        return 0
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    unknown = [k for k in kinds if k not in KINDS]
    if unknown:
        ap.error(f"--kinds {unknown}: expected some of {list(KINDS)}")
    cfg = {"factory": FACTORY, "ego": "agent_0", "opponent": "adversary_0", "others": tag.OTHERS,
           "ego_policy": f"{tag.MODULE}:FleeEgo", "train_opponents": list(tag.TRAIN),
           "held_out": tag.HELD_OUT,
           "env_kwargs": KINDS, "train_episodes": args.train_episodes, "held_episodes": args.held_episodes,
           "readout_episodes": args.readout_episodes, "epochs": args.epochs, "readout_window": 10,
           "novelty_threshold": NO_NOVELTY,
           "graph_seeds": "record train 3s, record held-out 3s+1, readout 3s+2; fit seed s",
           "timeout_s": args.timeout}
    config_path = args.out / "config.json"
    if config_path.is_file():
        held = json.loads(config_path.read_text())
        if held != cfg:
            diff = sorted(k for k in set(held) | set(cfg) if held.get(k) != cfg.get(k))
            ap.error(f"{config_path} was written with other settings ({', '.join(diff)}); use another --out")
    else:
        config_path.write_text(json.dumps(cfg, indent=1) + "\n")
    for seed in parse_seeds(args.seeds):
        for kind in kinds:
            path = args.out / f"{kind}.csv"
            if any(int(r["seed"]) == seed for r in read_rows(path)):
                continue
            row = one_run(kind, seed, cfg, args.work, args.domain)
            append_row(path, row)
            summarize(args.out)
            print(f"{kind} seed {seed}: correlation {row['corr_before']} -> {row['corr_after']}, {HELD} live "
                  f"{row['held_live_majority']} ({row['held_live_' + row['held_live_majority']]}/"
                  f"{row['held_live_episodes']}), training accuracy {row['train_live_balanced_accuracy']}, "
                  f"{row['wall_s']} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
