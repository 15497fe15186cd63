"""The figures of the README and docs/, recomputed from the committed files under results/.

Every result table of the documents and the result sentences tied to a file are listed in CHECKS, each with
the document and section it is in, the files it comes from, and how to recompute it. The test fails naming the
document, section, row and cell (or the sentence) whose text differs from the recomputation, and a row of a
checked table that nothing recomputes fails too. To tie a new figure, add an entry (section: a Place, the
document and the title its heading starts with):

    Table(name, section, header, rows, source)  a Markdown table, found by its header row in the section;
                                                rows() maps each row's first cell (Markdown stripped) to the
                                                other cells, formatted the README's way
    Text(name, section, template, values, source)  a sentence: template.format(**values()) must appear in
                                                the section (whitespace and ** ignored)
    Claim(name, check, source)                  a statement about the files: check() returns None or why not

Plain pytest, no ROS, no training: it reads summary.csv, runs/*/result.json and metrics.csv, config.json,
mds_distances.json and the baseline CSVs (written by bench/push_baselines.py, bench/keep_baselines.py and
bench/football_baselines.py; the Push and Football ones are re-derived here too).
"""
from __future__ import annotations

import csv
import importlib.util
from collections import Counter
import json
import math
import re
import string
import subprocess
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
README = ROOT / "README.md"
DOCS = ROOT / "docs"


@dataclass(frozen=True)
class Place:
    """A section of one document: the file (relative to the repository) and the start of its heading."""
    doc: str
    title: str

    def __str__(self) -> str:
        return f"{self.doc} section {self.title!r}"


def documents() -> dict[str, str]:
    """The text of the README and of every docs/*.md, by path relative to the repository."""
    return {str(p.relative_to(ROOT)): p.read_text() for p in [README, *sorted(DOCS.glob("*.md"))]}


# ---------------------------------------------------------------- reading the README

def headings(text: str) -> list[tuple[int, int, str]]:
    """(line index, level, title) of every Markdown heading outside fenced code."""
    out, fenced = [], False
    for i, line in enumerate(text.splitlines()):
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not fenced and (m := re.match(r"(#{1,6}) (.*)", line)):
            out.append((i, len(m.group(1)), m.group(2).strip()))
    return out


def section(text: str, title: str) -> str:
    """The section whose heading starts with title, its heading line included, up to the next heading of
    the same or a higher level."""
    lines, hs = text.splitlines(), headings(text)
    found = [(k, h) for k, h in enumerate(hs) if h[2].startswith(title)]
    if len(found) != 1:
        raise LookupError(f"{len(found)} headings start with {title!r} (expected exactly one)")
    k, (start, level, _) = found[0]
    end = next((i for i, lv, _ in hs[k + 1:] if lv <= level), len(lines))
    return "\n".join(lines[start:end])


def clean(cell: str) -> str:
    """A cell's text without Markdown: links to their text, no emphasis or backticks, single spaces."""
    cell = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", cell)
    cell = cell.replace("**", "").replace("*", "").replace("`", "")
    return re.sub(r"\s+", " ", cell).strip()


def tables(body: str) -> list[list[list[str]]]:
    """Every Markdown table of body outside fenced code, as rows of cleaned cells (header first, no rule)."""
    out, current, fenced = [], None, False
    for line in body.splitlines():
        stripped = line.strip()
        if stripped.startswith("```"):
            fenced = not fenced
        if not fenced and stripped.startswith("|"):
            cells = [clean(c) for c in stripped.strip("|").split("|")]
            if not all(re.fullmatch(r":?-+:?", c) for c in cells):
                current = current if current is not None else []
                current.append(cells)
                continue
            if current is not None:
                continue
        if current is not None:
            out.append(current)
            current = None
    if current is not None:
        out.append(current)
    return out


def prose(body: str) -> str:
    return re.sub(r"\s+", " ", body.replace("**", ""))


# ---------------------------------------------------------------- the checks

@dataclass
class Table:
    name: str
    section: Place
    header: tuple[str, ...]
    rows: Callable[[], dict[str, list[str]]]
    source: str
    index: int = 0  # which of the section's tables with this header

    def errors(self, texts: dict[str, str]) -> list[str]:
        where = f"{self.section}, table ({' | '.join(self.header)})"
        body = section(texts[self.section.doc], self.section.title)
        found = [t for t in tables(body) if tuple(t[0]) == self.header]
        if len(found) <= self.index:
            return [f"{where}: not found (table {self.index} with that header)"]
        readme_rows = {r[0]: r[1:] for r in found[self.index][1:]}
        expected = self.rows()
        errors = [f"{where}: row {k!r} has no source in {self.source} (tie it in test_readme_results.CHECKS)"
                  for k in readme_rows if k not in expected]
        errors += [f"{where}: row {k!r} ({' | '.join(v)}) from {self.source} is missing"
                   for k, v in expected.items() if k not in readme_rows]
        for key, cells in expected.items():
            got = readme_rows.get(key)
            if got is None:
                continue
            if len(got) != len(cells):
                errors.append(f"{where}, row {key!r}: {len(got)} cells, expected {len(cells)}")
                continue
            for column, want, have in zip(self.header[1:], cells, got):
                if want != have:
                    errors.append(f"{where}, row {key!r}, column {column!r}: the text says {have!r}, "
                                  f"{self.source} gives {want!r}")
        return errors


@dataclass
class Text:
    name: str
    section: Place
    template: str
    values: Callable[[], dict]
    source: str

    def errors(self, texts: dict[str, str]) -> list[str]:
        want = re.sub(r"\s+", " ", self.template.format(**self.values()))
        body = prose(section(texts[self.section.doc], self.section.title))
        if want in body:
            return []
        prefix = re.sub(r"\s+", " ", next(string.Formatter().parse(self.template))[0])
        at = body.find(prefix) if prefix else -1
        readme_says = body[at:at + len(want) + 20] if at >= 0 else f"(nothing starting with {prefix!r})"
        return [f"{self.section}: expected {want!r} (from {self.source}); "
                f"the text says {readme_says!r}"]


@dataclass
class Claim:
    name: str
    check: Callable[[], str | None]
    source: str

    def errors(self, texts: dict[str, str]) -> list[str]:
        why = self.check()
        return [] if why is None else [f"{self.name} ({self.source}): {why}"]


# ---------------------------------------------------------------- the files

def f2(x: float) -> str:
    return f"{x:.2f}"


def pm(mean: float, std: float) -> str:
    return f"{mean:.2f} +- {std:.2f}"


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@lru_cache(maxsize=None)
def config(study: str) -> dict:
    return json.loads((RESULTS / study / "config.json").read_text())


@lru_cache(maxsize=None)
def summary(study: str) -> dict[str, tuple[float, float]]:
    return {r["method"]: (float(r["final_test_return_mean"]), float(r["final_test_return_std"]))
            for r in read_csv(RESULTS / study / "summary.csv")}


def finished_seeds(study: str, method: str) -> list[int]:
    """The config's seeds whose run has finished (a study's runs may fill in over sessions)."""
    return [s for s in config(study)["seeds"]
            if (RESULTS / study / "runs" / method / f"seed_{s}" / "result.json").exists()]


def finals(study: str, method: str) -> list[float]:
    """Each finished seed's final test return (runs/<method>/seed_<k>/result.json), in the config's seed
    order."""
    return [json.loads((RESULTS / study / "runs" / method / f"seed_{s}" / "result.json").read_text())
            ["final_test_return"] for s in finished_seeds(study, method)]


@lru_cache(maxsize=None)
def metrics(study: str, method: str, seed: int) -> list[dict]:
    return read_csv(RESULTS / study / "runs" / method / f"seed_{seed}" / "metrics.csv")


def peak(study: str, method: str) -> str:
    """The best point of the mean (over seeds) curve of test_return_ma: "-4.10 at 147k"."""
    runs = [metrics(study, method, s) for s in config(study)["seeds"]]
    steps = [int(r["step"]) for r in runs[0]]
    curve = np.mean([[float(r["test_return_ma"]) for r in run] for run in runs], axis=0)
    best = int(np.argmax(curve))
    return f"{curve[best]:.2f} at {round(steps[best] / 1000)}k"


def per_seed(study: str, method: str) -> str:
    return ", ".join(f2(x) for x in finals(study, method))


def study_rows(study: str, columns: tuple[str, ...], label: Callable[[str], str] = str) -> dict:
    cells = {"final test reward": lambda m: pm(*summary(study)[m]), "per seed": lambda m: per_seed(study, m),
             "peak of the mean curve": lambda m: peak(study, m)}
    return {label(m): [cells[c](m) for c in columns] for m in summary(study)}


@lru_cache(maxsize=None)
def push_baselines() -> dict[tuple[str, float], dict]:
    return {(r["defender_start"], float(r["d"])): r for r in read_csv(RESULTS / "push_baselines.csv")}


@lru_cache(maxsize=None)
def keep_baselines() -> dict[float, dict]:
    return {float(r["mass"]): r for r in read_csv(RESULTS / "keep_baselines.csv")}


@lru_cache(maxsize=None)
def football_baselines() -> dict[tuple[str, str, str], dict]:
    rows = read_csv(RESULTS / "football_baselines.csv")
    return {(r["pool"], r["goalkeeper"], r["shooters"]): r for r in rows}


def fb(pool: str, keeper: str, shooters: str, field: str) -> float:
    return float(football_baselines()[pool, keeper, shooters][field])


TEST_SHOOTERS = [f"pi_{i}" for i in range(3, 10)]
POOL_KEEPERS = ("gk_0", "gk_5", "gk_9")


def diversity(pool_dir: str) -> dict[tuple[str, str], float]:
    return {(r["shooter"], r["goalkeeper"]): float(r["goal_rate"])
            for r in read_csv(RESULTS / pool_dir / "diversity.csv")}


def diversity_rows(pool_dir: str) -> dict:
    rates = diversity(pool_dir)
    keepers = list(dict.fromkeys(k for _, k in rates))
    return {f"pi_{i} ({'train' if i < 3 else 'test'})": [f2(rates[f"pi_{i}", k]) for k in keepers]
            for i in range(10)}


def report(pool_dir: str) -> dict:
    return json.loads((RESULTS / pool_dir / "report.json").read_text())


def keep_mds() -> tuple[list[str], np.ndarray, list[float]]:
    d = json.loads((RESULTS / "keep" / "mds_distances.json").read_text())
    return d["opponents"], np.array(d["centroid_distances"]), d["spread"]


def keep_pair(a: str, b: str) -> str:
    names, dist, _ = keep_mds()
    return f"{dist[names.index(a), names.index(b)]:.4f}"


def representation_use(name: str) -> list[dict]:
    return read_csv(RESULTS / name)


def loss(row: dict, which: str) -> float:
    """How much freezing the representation costs (positive: the frozen policy is worse)."""
    return float(row[which]) - float(row[f"{which}_frozen_z"])


def last_entropies(study: str) -> list[float]:
    cfg = config(study)
    return [float(metrics(study, m, s)[-1]["charts/entropy"]) for m in cfg["methods"] for s in cfg["seeds"]]


def timing(study: str) -> dict:
    rows = read_csv(RESULTS / study / "timing.csv")
    return {"wall_s": float(rows[-1]["wall_s"]), "runs": int(rows[-1]["runs_finished"])}


def _push_text_values() -> dict:
    means = {m: v[0] for m, v in summary("push").items()}
    gaps = [means["dpiqn"] - v for m, v in means.items() if m != "dpiqn"]
    b = push_baselines()["target", 0.5]
    mds = json.loads((RESULTS / "push" / "mds_distances.json").read_text())
    uniform = [v[0] for v in summary("push_uniform_start").values()]
    return {"gap_lo": min(gaps), "gap_hi": max(gaps), "random": float(b["random"]),
            "constant": float(b["best_constant"]), "constant_action": b["best_constant_action"],
            "head": float(b["head_for_target"]),
            "mds": ", ".join(f"{v:.2f} ({k})" for k, v in sorted(mds.items(), key=lambda kv: kv[1])),
            "uniform_lo": min(uniform), "uniform_hi": max(uniform),
            "d2max": pm(*summary("push_uniform_start_d2max")["dqn+mpr-nors"]),
            "minutes": timing("push")["wall_s"] / 60}


def _push_baseline_beats_learners() -> str | None:
    head = float(push_baselines()["target", 0.5]["head_for_target"])
    best = max(v[0] for v in summary("push").values())
    return None if head > best else f"head_for_target {head} does not beat the best learner's mean {best}"


def _keep_text_values() -> dict:
    s, b = summary("keep"), keep_baselines()[0.1]
    use = {(r["method"], int(r["seed"])): r for r in representation_use("keep_representation_use.csv")}
    nors = [r for (m, _), r in use.items() if m == "ppo+mpr-nors"]
    rs0 = use["ppo+mpr-rs", 0]
    d2max = representation_use("keep_d2max_representation_use.csv")
    best_seed = max(((m, k, x) for m in s for k, x in enumerate(finals("keep", m))), key=lambda t: t[2])
    names, dist, spread = keep_mds()
    upper = dist[np.triu_indices(len(dist), 1)]
    return {"nothing": float(b["nothing"]), "feedback": float(b["feedback"]), "oracle": float(b["oracle"]),
            "gap": float(b["oracle"]) - float(b["feedback"]),
            "ppo_nors": abs(s["ppo"][0] - s["ppo+mpr-nors"][0]),
            "best_run": best_seed[2], "best_run_seed": best_seed[1],
            "nors_test": max(loss(r, "test") for r in nors),
            "nors_train": max(loss(r, "train") for r in nors),
            "rs0_test": loss(rs0, "test"), "rs0_train": loss(rs0, "train"),
            "rs0_train_z": float(rs0["train"]), "rs0_frozen": float(rs0["train_frozen_z"]),
            "d2max_lo": min(loss(r, "test") for r in d2max), "d2max_hi": max(loss(r, "test") for r in d2max),
            "d2max": pm(*summary("keep_d2max")["ppo+mpr-nors"]), "ppo": pm(*s["ppo"]),
            "d2max_minutes": timing("keep_d2max")["wall_s"] / 60, "minutes": timing("keep")["wall_s"] / 60,
            "seconds": timing("keep")["wall_s"],
            "mds_lo": upper.min(), "mds_hi": upper.max(), "spread_lo": min(spread), "spread_hi": max(spread),
            "p45_0": keep_pair("(45,1,0.5)", "(0,1,0.3)"), "pm45_0": keep_pair("(-45,1,0.5)", "(0,1,0.3)"),
            "pm45_m90": keep_pair("(-45,1,0.5)", "(-90,1.5,0.7)"),
            "p90_45": keep_pair("(90,1,0.4)", "(45,1,0.5)"), "p90_170": keep_pair("(90,1,0.4)", "(170,2,1)"),
            "p01_m45": keep_pair("(0,1,1)", "(-45,1,0.5)"), "p01_0": keep_pair("(0,1,1)", "(0,1,0.3)")}


def _d2max_better_in_every_seed() -> str | None:
    worse = [k for k, (a, b) in enumerate(zip(finals("keep_d2max", "ppo+mpr-nors"), finals("keep", "ppo")))
             if a <= b]
    return None if not worse else f"d2-normalised MPR-NoRS is not better than PPO in seeds {worse}"


def _football_rows() -> dict:
    rows = study_rows("football_v2", ("final test reward", "per seed"))
    for keeper, label in (("idle", "stands still (idle)"), ("random", "uniformly random")):
        per = ", ".join(f2(fb("v2", keeper, s, "reward_per_episode")) for s in TEST_SHOOTERS)
        rows[f"fixed, not learned: {label}"] = [f2(fb("v2", keeper, "pi_3..pi_9", "reward_per_episode")),
                                                f"per test shooter pi_3 .. pi_9: {per}"]
    return rows


def _football_text_values() -> dict:
    cfg, s = config("football_v2"), summary("football_v2")
    ppo = cfg["ppo"]
    rows = [football_baselines()["v2", k, "pi_3..pi_9"] for k in ("idle", "random", *POOL_KEEPERS)]
    per_episode = [int(r["rounds"]) / int(r["episodes"]) for r in rows]
    seeds = [x for m in s for x in finals("football_v2", m)]
    mds = json.loads((RESULTS / "football_v2" / "mds_distances.json").read_text())
    dist = np.array(mds["centroid_distances"])
    upper = dist[np.triu_indices(len(dist), 1)]
    first = summary("football")
    more = {m: float(metrics("football_more_updates", m, 0)[-1]["charts/entropy"])
            for m in ("ppo", "ppo+mpr-nors")}
    ent = last_entropies("football_v2")
    best = max(s, key=lambda m: s[m][0])
    return {"entropy_coef": ppo["entropy_coef"], "buffer": ppo["buffer_episodes"],
            "collections": ppo["buffer_episodes"] // cfg["num_envs"], "num_envs": cfg["num_envs"],
            "updates": ppo["update_iterations"], "batch": ppo["minibatch_size"],
            "enc_updates": ppo["encoder_updates"], "enc_batch": ppo["encoder_batch_size"],
            "lr": f"{ppo['learning_rate']:g}".replace("0.0003", "3e-4"),
            "steps": f"{cfg['total_steps']:,}", "test_every": f"{cfg['test_every']:,}",
            "test_episodes": cfg["test_episodes"], "ma": cfg["moving_average"],
            "ma_episodes": cfg["moving_average"] * cfg["test_episodes"],
            "idle": fb("v2", "idle", "pi_3..pi_9", "reward_per_episode"),
            "best": best, "best_mean": s[best][0],
            "idle_lo": fb("v2", "idle", "pi_3..pi_9", "goals_per_round_min"),
            "idle_hi": fb("v2", "idle", "pi_3..pi_9", "goals_per_round_max"),
            "random_lo": fb("v2", "random", "pi_3..pi_9", "goals_per_round_min"),
            "random_hi": fb("v2", "random", "pi_3..pi_9", "goals_per_round_max"),
            "gk_lo": min(fb("v2", k, "pi_3..pi_9", "goals_per_round_min") for k in POOL_KEEPERS),
            "gk_hi": max(fb("v2", k, "pi_3..pi_9", "goals_per_round_max") for k in POOL_KEEPERS),
            "rounds_lo": min(per_episode), "rounds_hi": max(per_episode),
            "ent_lo": min(ent), "ent_hi": max(ent), "runs": len(ent), "uniform": math.log(12),
            "seed_lo": min(seeds), "seed_hi": max(seeds),
            "mds_lo": upper.min(), "mds_hi": upper.max(),
            "spread_lo": min(mds["spread"]), "spread_hi": max(mds["spread"]),
            "first": ", ".join(f"{m} {pm(*first[m])}" for m in first),
            "first_idle": fb("v1", "idle", "pi_3..pi_9", "reward_per_episode"),
            "more_ppo": more["ppo"], "more_nors": more["ppo+mpr-nors"],
            "more_ppo_r": summary("football_more_updates")["ppo"][0],
            "more_nors_r": summary("football_more_updates")["ppo+mpr-nors"][0],
            "minutes": timing("football_v2")["wall_s"] / 60, "late_runs": timing("football_v2")["runs"]}


def _pool_text_values() -> dict:
    v1, v2 = report("football_pool"), report("football_pool_v2")
    rates1, rates2 = diversity("football_pool"), diversity("football_pool_v2")
    idle1 = [x for (_, k), x in rates1.items() if k == "idle"]
    idle2 = [x for (_, k), x in rates2.items() if k == "idle"]
    moving2 = [x for (_, k), x in rates2.items() if k != "idle"]
    pool = json.loads((RESULTS / "football_pool_v2" / "pool" / "pool.json").read_text())["pairs"].values()
    entropy, goal = [p["final_shooter_entropy"] for p in pool], [p["final_goal_rate"] for p in pool]
    wall = [p["wall_s"] for p in pool]
    return {"v1_mean": v1["between_shooters_d2_mean"], "v1_lo": v1["between_shooters_d2_range"][0],
            "v1_hi": v1["between_shooters_d2_range"][1], "v1_noise": v1["same_shooter_d2_mean"],
            "v1_idle_lo": min(idle1), "v1_idle_hi": max(idle1),
            "v2_mean": v2["between_shooters_d2_mean"], "v2_lo": v2["between_shooters_d2_range"][0],
            "v2_hi": v2["between_shooters_d2_range"][1], "v2_noise": v2["same_shooter_d2_mean"],
            "v2_ratio": v2["between_shooters_d2_mean"] / v2["same_shooter_d2_mean"],
            "v1_ratio": v1["between_shooters_d2_mean"] / v1["same_shooter_d2_mean"],
            "ent_lo": min(entropy), "ent_hi": max(entropy), "goal_lo": min(goal), "goal_hi": max(goal),
            "wall_lo": min(wall), "wall_hi": max(wall),
            "moving_lo": min(moving2), "moving_hi": max(moving2),
            "idle_lo": min(idle2), "idle_hi": max(idle2)}


def _pool_exceptions() -> str | None:
    """The v2 sentence names the one (shooter, goalkeeper) pair scoring no more than against idle."""
    rates = diversity("football_pool_v2")
    below = sorted((s, k) for (s, k), x in rates.items() if k != "idle" and x <= rates[s, "idle"])
    return None if below == [("pi_0", "gk_5")] else f"pairs scoring no more than against idle: {below}"


def graph_readouts(log: str) -> tuple[Counter, float]:
    """(readouts counted, mean return) of an mpr_graph log under results/."""
    text = (RESULTS / log).read_text()
    found = re.findall(r"\[monitor\] episode \d+ vs \S+: return \S+, nearest known opponent (d=[0-9.]+)",
                       text)
    mean = float(re.findall(r"\[launch\] \d+ episodes, mean return (\S+)", text)[-1])
    return Counter(found), mean


def _readout_values() -> dict:
    shipped = json.loads((RESULTS / "readouts" / "shipped.json").read_text())
    offline = json.loads((RESULTS / "readouts" / "offline.json").read_text())
    report = json.loads((RESULTS / "bags" / "offline" / "checkpoint.json").read_text())
    g, g_mean = graph_readouts("readouts/graph_shipped_d05.log")
    o, o_mean = graph_readouts("bags/offline_graph_d05.log")
    held = report["held_out_nearest"]["d=0.5"]
    return {
        "shipped_n": shipped["neighbour_readouts"], "shipped_of": shipped["config"]["test_episodes"],
        "shipped_ba": shipped["balanced_accuracy"],
        "g75": g["d=0.75"], "g3": g["d=0.3"], "g1": g["d=1"], "g01": g["d=0.1"],
        "g_n": g["d=0.3"] + g["d=0.75"], "g_of": sum(g.values()),
        "o3": o["d=0.3"], "o75": o["d=0.75"], "o1": o["d=1"], "o01": o["d=0.1"],
        "o_n": o["d=0.3"] + o["d=0.75"], "o_of": sum(o.values()), "o_mean": o_mean,
        "offline_n": offline["neighbour_readouts"], "offline_of": offline["config"]["test_episodes"],
        "offline_ba": offline["balanced_accuracy"],
        "loss0": report["losses"][0], "loss1": report["losses"][-1],
        "corr0": report["correlations"][0], "corr1": report["correlations"][-1],
        "held3": held.get("d=0.3", 0), "held01": held.get("d=0.1", 0), "held75": held.get("d=0.75", 0),
    }


RESULTS_MD = "docs/results.md"
PUSH, KEEP = Place(RESULTS_MD, "Results: Push"), Place(RESULTS_MD, "Results: Keep")
FOOTBALL, READOUT = Place(RESULTS_MD, "Results: Football"), Place(RESULTS_MD, "The readout in the graph")
BAGS = Place("docs/bags.md", "Sample bags and offline training")
CHOICES = Place("docs/choices.md", "Choices where the paper is silent")
POOL = Place("docs/football.md", "The shooter pool")
GRAPH = Place("docs/graph.md", "The ROS 2 graph")


def _keep_offline_values() -> dict:
    rows = json.loads((RESULTS / "keep_offline" / "summary.json").read_text())["rows"]
    before = np.array([r["correlation_before"] for r in rows])
    after = np.array([r["correlation_after"] for r in rows])
    return {"before": before.mean(), "before_std": before.std(ddof=1), "after": after.mean(),
            "after_std": after.std(ddof=1), "n": len(rows), "rose": int(np.sum(after > before))}


REPRODUCTION = {name: Place("docs/reproduction.md", title) for name, title in (
    ("push", "Push, 50,000 steps"), ("push_200k", "Push at 4x the budget"), ("keep", "Keep,"),
    ("football", "Football,"), ("football_keep_schedule", "Football at Keep's update schedule"))}
REPRODUCTION_HEADER = ("what", "final test return", "95% interval", "seeds")


def _reproduction_rows(name: str) -> dict:
    """The rows of a docs/reproduction.md table from results/reproduction/<name>.csv: the mean and the
    bootstrap interval to 2 decimals, the seeds; rows not run yet, and fractions the gain cannot give."""
    rows = {}
    for r in read_csv(RESULTS / "reproduction" / f"{name}.csv"):
        if r["role"] == "fixed":
            rows[r["label"]] = [f2(float(r["mean"])), "", "not learned"]
        elif r["mean"] == "":
            rows[r["label"]] = [r["note"] or "not run yet", "", r["seeds"]]
        else:
            span = f"[{f2(float(r['ci_low']))}, {f2(float(r['ci_high']))}]" if r["ci_low"] else ""
            rows[r["label"]] = [f2(float(r["mean"])), span, r["seeds"]]
    return rows


def _oracle_values() -> dict:
    """The README's and docs/reproduction.md's sentences on the oracle bound, from the reproduction CSVs."""
    rows = {(r["table"], r["label"]): r for name in REPRODUCTION
            for r in read_csv(RESULTS / "reproduction" / f"{name}.csv")}

    def v(table, label, key="mean"):
        return float(rows[table, label][key])
    return {"push_gain": v("push", "oracle - plain"), "push_lo": v("push", "oracle - plain", "ci_low"),
            "push_hi": v("push", "oracle - plain", "ci_high"), "keep_gain": v("keep", "oracle - plain"),
            "keep_nors": v("keep", "captured by ppo+mpr-nors"),
            "keep_d2max": v("keep", "captured by ppo+mpr-nors, d2 normalised"),
            "keep_seeds": rows["keep", "ppo+oracle"]["seeds"],
            "keep_lo": v("keep", "oracle - plain", "ci_low"),
            "keep_hi": v("keep", "oracle - plain", "ci_high"),
            "nors_lo": v("keep", "captured by ppo+mpr-nors", "ci_low"),
            "nors_hi": v("keep", "captured by ppo+mpr-nors", "ci_high"),
            "d2max_lo": v("keep", "captured by ppo+mpr-nors, d2 normalised", "ci_low"),
            "d2max_hi": v("keep", "captured by ppo+mpr-nors, d2 normalised", "ci_high"),
            "keep_rs": v("keep", "captured by ppo+mpr-rs"),
            "long_oracle": v("push_200k", "dqn+oracle"), "long_plain": v("push_200k", "dqn"),
            "long_gain": v("push_200k", "oracle - plain"),
            "long_lo": v("push_200k", "oracle - plain", "ci_low"),
            "long_hi": v("push_200k", "oracle - plain", "ci_high"),
            "long_seeds": rows["push_200k", "dqn+oracle"]["seeds"]}


def _freezing_costs(name: str) -> dict:
    """The range of what freezing the representation (or told vector) costs, per bench/representation_use.py's
    csv: test and train return as trained minus frozen, and the train returns (plain runs, played once,
    left out)."""
    rows = [r for r in read_csv(RESULTS / name) if r["test_frozen_z"] != ""]
    test = [float(r["test"]) - float(r["test_frozen_z"]) for r in rows]
    train = [float(r["train"]) - float(r["train_frozen_z"]) for r in rows]
    trained = [float(r["train"]) for r in rows]
    return {"test_lo": min(test), "test_hi": max(test), "train_lo": min(train), "train_hi": max(train),
            "trained_lo": min(trained), "trained_hi": max(trained)}


def _held_against_plain(name: str) -> dict:
    """bench/representation_use.py's csv of a study with plain runs: the mean returns of the plain runs and of
    the phi or oracle runs held at the frozen input, and what the true input adds per seed on train."""
    rows = read_csv(RESULTS / name)
    plain = [r for r in rows if r["test_frozen_z"] == ""]
    held = [r for r in rows if r["test_frozen_z"] != ""]

    def mean(rs, key):
        return float(np.mean([float(r[key]) for r in rs]))
    return {"held_train": mean(held, "train_frozen_z"), "plain_train": mean(plain, "train"),
            "held_test": mean(held, "test_frozen_z"), "plain_test": mean(plain, "test"),
            "held_gain": mean(held, "train_frozen_z") - mean(plain, "train"),
            "train_add": mean(held, "train") - mean(held, "train_frozen_z"), **_freezing_costs(name)}


def _push_200k_phi_values() -> dict:
    """docs/reproduction.md's paragraphs on the 200,000-step runs with phi: their rows, their wall times and
    bench/representation_use.py's returns of them as trained and frozen (means over seeds, and the range of
    what freezing costs per seed)."""
    rows = {r["label"]: r for r in read_csv(RESULTS / "reproduction" / "push_200k.csv")}
    use = read_csv(RESULTS / "push_200k_representation_use.csv")
    walls = [json.loads(f.read_text())["wall_s"]
             for f in (RESULTS / "push_200k" / "runs").glob("*/seed_*/result.json")]
    out = {"oracle": float(rows["dqn+oracle"]["mean"]), "plain": float(rows["dqn"]["mean"]),
           "wall_median": f"{np.median(walls):,.0f}", "wall_lo": f"{min(walls):,.0f}",
           "wall_hi": f"{max(walls):,.0f}", "runs": len(walls)}
    for key, label in (("d", "dpiqn"), ("n", "dqn+mpr-nors"), ("r", "dqn+mpr-rs")):
        row = rows[label]
        out.update({key: float(row["mean"]), f"{key}_lo": float(row["ci_low"] or "nan"),
                    f"{key}_hi": float(row["ci_high"] or "nan"), f"{key}_seeds": int(row["seeds"])})
        mine = [r for r in use if r["method"] == label]
        out[f"{key}_played"] = len(mine)
        for col in ("test", "test_frozen_z", "train", "train_frozen_z"):
            out[f"{key}_{col}"] = float(np.mean([float(r[col]) for r in mine]))
        for side in ("test", "train"):
            cost = [float(r[side]) - float(r[f"{side}_frozen_z"]) for r in mine]
            out.update({f"{key}_{side}_cost_lo": min(cost), f"{key}_{side}_cost_hi": max(cost)})
    out["d_above"] = sum(float(x) > out["oracle"] for x in rows["dpiqn"]["per_seed"].split())
    for key, label in (("n", "captured by dqn+mpr-nors"), ("r", "captured by dqn+mpr-rs")):
        if label in rows:
            out.update({f"{key}_captured": float(rows[label]["mean"]),
                        f"{key}_captured_lo": float(rows[label]["ci_low"]),
                        f"{key}_captured_hi": float(rows[label]["ci_high"])})
    return out


def _bag_kill_values() -> dict:
    """bench/bag_kill.py's csv: the most messages and seconds a SIGKILL of the writer lost, per rate."""
    rows = read_csv(RESULTS / "bench_bag_kill.csv")
    out = {}
    for rate, key in ((1000.0, "fast"), (31.0, "slow")):
        rs = [r for r in rows if float(r["rate_steps_s"]) == rate]
        out.update({f"{key}_lost": f"{max(int(r['lost']) for r in rs):,}",
                    f"{key}_s": max(float(r["lost_s"]) for r in rs), f"{key}_kills": len(rs)})
    return out


def _recorder_cost_values() -> dict:
    """bench/recorder_cost.py's csv: the median CPU per message of each variant (runs without a stall), their
    ratio, and what the stalled runs lost."""
    rows = read_csv(RESULTS / "bench_recorder_cost.csv")
    calm = [r for r in rows if float(r["stall_s"]) == 0]
    out = {v: float(np.median([float(r["us_per_msg"]) for r in calm if r["variant"] == v]))
           for v in ("single", "events", "receive")}

    def share(variant):
        return 100 * float(np.median([float(r["core_share"]) for r in calm if r["variant"] == variant]))

    out.update(ratio=out["single"] / out["events"], rounds=len(calm) // 3, share=share("events"),
               share_single=share("single"), rate=f"{float(calm[0]['rate']):,.0f}")
    stalled = {r["variant"]: r for r in rows if float(r["stall_s"]) > 0}
    out.update(stall=f"{float(stalled['events']['stall_s']):.0f}",
               sent=f"{int(stalled['events']['published']):,}",
               lost_single=f"{int(stalled['single']['lost']):,}",
               lost_events=f"{int(stalled['events']['lost']):,}")
    return out


def _football_oracle_values() -> dict:
    """docs/reproduction.md's Football paragraph: the oracle's row and gain, and its runs' final entropies."""
    rows = {r["label"]: r for r in read_csv(RESULTS / "reproduction" / "football.csv")}
    ent = last_entropies("football_oracle")
    return {"oracle": float(rows["ppo+oracle"]["mean"]), "plain": float(rows["ppo"]["mean"]),
            "gain": float(rows["oracle - plain"]["mean"]), "lo": float(rows["oracle - plain"]["ci_low"]),
            "hi": float(rows["oracle - plain"]["ci_high"]), "ent_lo": min(ent), "ent_hi": max(ent),
            "runs": len(ent), "uniform": math.log(12)}


def _football_keep_schedule_values() -> dict:
    """docs/reproduction.md's paragraph on Football at Keep's schedule: its rows, its runs' last entropies."""
    rows = {r["role"]: r for r in read_csv(RESULTS / "reproduction" / "football_keep_schedule.csv")}
    ent = [float(read_csv(f)[-1]["charts/entropy"])
           for f in sorted((RESULTS / "football_oracle_more_updates" / "runs").glob("*/seed_*/metrics.csv"))]
    return {"oracle": float(rows["oracle"]["mean"]), "plain": float(rows["plain"]["mean"]),
            "seeds": int(rows["plain"]["seeds"]), "gain": float(rows["gain"]["mean"]),
            "lo": float(rows["gain"]["ci_low"]), "hi": float(rows["gain"]["ci_high"]),
            "ent_lo": min(ent), "ent_hi": max(ent), "runs": len(ent), "idle": float(rows["fixed"]["mean"]),
            "mpr": float(rows["mpr"]["mean"]), "mpr_lo": float(rows["mpr"]["ci_low"]),
            "mpr_hi": float(rows["mpr"]["ci_high"])}


FLEET = Place("docs/graph.md", "A fleet")


def _encoder_sources_values() -> dict:
    """bench/encoder_sources.py's csv: one N-robot encoder's p50 and p99 over N encoders', per N."""
    rows = {int(r["sources"]): r for r in read_csv(RESULTS / "bench_encoder_sources.csv")}
    return {f"{q}{n}": float(rows[n][f"ratio_{q}"]) for n in rows for q in ("p50", "p99")}


def _cold_work_values() -> dict:
    """bench/cold_work.py's csv: the medians over rounds of the warm p50 and the sleeping ratios."""
    rows = read_csv(RESULTS / "bench_cold_work.csv")

    def med(workload, key):
        return float(np.median([float(r[key]) for r in rows if r["workload"] == workload]))
    return {"env_warm": med("push_env_step", "warm_p50_us"),
            "env_ratio": med("push_env_step", "sleeping_vs_warm"),
            "phi_ratio": med("phi_step", "sleeping_vs_warm"),
            "env_poll": med("push_env_step", "poll_idle_vs_warm"),
            "phi_poll": med("phi_step", "poll_idle_vs_warm")}


GRAPH_HOPS = Place("docs/benchmarks.md", "Where a lockstep step goes")
GRAPH_HOPS_HEADER = ("hop", "separate p50", "separate p99", "composed p50", "composed p99")


def _graph_hops_rows() -> dict:
    """bench/graph_hops.py's csv: each hop's p50 and p99 (us), separate processes and composed."""
    rows = read_csv(RESULTS / "bench_graph_hops.csv")
    out = {}
    for r in rows:
        cells = (f"{float(r['p50_us']):.0f}", f"{float(r['p99_us']):.0f}")
        out.setdefault(r["hop"], {})[r["variant"]] = cells
    return {hop: [*v["separate"], *v["composed"]] for hop, v in out.items()}


def _graph_steps_values() -> dict:
    """bench/graph_steps.py's csv: the medians over rounds of each rate and ratio, and each round's
    ratios."""
    rows = read_csv(RESULTS / "bench_graph_steps.csv")
    values = {k: float(np.median([float(r[k]) for r in rows])) for k in rows[0] if k not in ("peer_ref",)}
    for key in ("ratio_events_vs_single", "ratio_events_vs_ring_single", "ratio_composed_vs_single",
                "ratio_events_vs_peer", "ratio_composed_vs_peer"):
        values[key + "_rounds"] = ", ".join(f"{float(r[key]):.2f}" for r in rows)
    values["ratio_events_vs_ring_events"] = float(np.median(
        [float(r["graph_events_steps_s"]) / float(r["ring_events_round_trips_s"]) for r in rows]))
    return values


def _graph_poll_idle_values() -> dict:
    """bench/graph_steps.py's rounds on a quiet host with and without polling idle: per setting the medians
    of the rates and ratios, and each round's ratios."""
    rows = read_csv(RESULTS / "bench_graph_steps_poll_idle.csv")
    out = {}
    for tag, flag in (("", "False"), ("_poll", "True")):
        mine = [r for r in rows if r["poll_idle"] == flag]
        out[f"rounds{tag}"] = len(mine)
        for key in ("ping_pong_single_round_trips_s", "graph_events_steps_s", "graph_composed_steps_s",
                    "ratio_events_vs_single", "ratio_events_vs_ring_single", "ratio_composed_vs_single"):
            out[key + tag] = float(np.median([float(r[key]) for r in mine]))
            out[key + tag + "_rounds"] = ", ".join(f"{float(r[key]):.2f}" for r in mine)
    for key in ("ping_pong_single_round_trips_s", "graph_events_steps_s", "graph_composed_steps_s"):
        out[key + "_gain"] = out[key + "_poll"] / out[key]
    steal = [float(r["steal_pct"]) for r in rows]
    out.update(steal_lo=min(steal), steal_hi=max(steal))
    return out


FLEET_SOAK_HEADER = ("run", "command", "wall s", "bridges' messages lost", "episodes assembled from the bag",
                     "refits", "memory after warm-up", "recorder's CPU")
FLEET_SOAKS = {"alone, 2,600 episodes each": "bench_fleet_soak_10min",
               "old recorder, alone, 1,500 episodes each": "bench_fleet_soak_short",
               "old recorder, alone, 2,200 episodes each": "bench_fleet_soak_long",
               "old recorder, beside other work, 700 episodes each": "bench_fleet_soak"}


def _fleet_soak_rows() -> dict:
    """bench/fleet_soak.py's summaries: per run its command (from config.json), the bridges' messages lost
    of those published, the episodes assembled of those complete, refits, memory growth, the recorder's
    CPU."""
    out = {}
    for name, folder in FLEET_SOAKS.items():
        rows = read_csv(RESULTS / folder / "summary.csv")
        config = json.loads((RESULTS / folder / "config.json").read_text())
        steps = [r for r in rows if r["robot"] and r["published"] and not r["topic"].startswith("episodes")]
        episodes = [r for r in rows if r["topic"].startswith("episodes")]
        growth = [float(r["bagged"].split()[1].rstrip("%"))
                  for r in rows if r["topic"].startswith("process ")]
        run = next(r for r in rows if r["topic"] == "run")
        lost, published = sum(int(r["lost"]) for r in steps), sum(int(r["published"]) for r in steps)
        assembled, complete = (sum(int(r[k]) for r in episodes) for k in ("bagged", "published"))
        cpu = next(r["lost"].split()[1] for r in rows if r["topic"] == "process recorder")
        out[name] = [f"python bench/fleet_soak.py --episodes {config['episodes']} --out results/{folder}",
                     run["received_here"].split()[1], f"{lost:,} of {published:,}",
                     f"{assembled:,} of {complete:,}", run["bagged"].split()[1],
                     f"{min(growth):+.1f}% to {max(growth):+.1f}%", cpu]
    return out


BENCHMARKS = Place("docs/benchmarks.md", "Every benchmark")


def _ray_overhead_values() -> dict:
    """bench/ray_overhead.py's csvs: the medians and each pair's figure of both parts, and the study medians
    of the code before the step counter had a module of its own."""
    rows = read_csv(RESULTS / "bench_ray_overhead.csv")
    run = [r for r in rows if r["part"] == "run_overhead"]
    figures = [float(r["figure"]) for r in run]
    values = {"run": float(np.median(figures)), "runs": ", ".join(f"{x:+.3f}" for x in figures),
              "load": float(run[0]["load1_at_start"])}

    def studies(rows, steps):  # the runs' steps tell the two studies apart
        return [r for r in rows if r["part"] == "study_runs_per_hour_ratio" and r["steps"] == steps]

    for name, plural, steps in (("study", "studies", "20000"), ("long", "longs", "100000")):
        pairs = studies(rows, steps)
        figures = [float(r["figure"]) for r in pairs]
        before = studies(read_csv(RESULTS / "bench_ray_overhead_before.csv"), steps)
        values.update({name: float(np.median(figures)), plural: ", ".join(f"{x:.3f}" for x in figures),
                       f"n_{plural}": len(pairs), f"{name}_s": np.mean([float(r["ray_s"]) for r in pairs]),
                       f"before_{name}": float(np.median([float(r["figure"]) for r in before]))})
    values["study_load"] = float(studies(rows, "20000")[0]["load1_at_start"])
    return values


RELIABILITY = Place("docs/reliability.md", "Reliability")
RELIABILITY_HEADER = ("fault or attack", "tried", "survived", "tests", "what surviving means")


def _reliability_rows() -> dict:
    """tools/reliability_report.py's table, recomputed from the committed junit output of the fault tests."""
    spec = importlib.util.spec_from_file_location("reliability_report",
                                                  ROOT / "tools" / "reliability_report.py")
    report = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(report)
    rows = report.table(RESULTS / "reliability" / "junit.xml")
    assert rows == [{k: (int(v) if k in ("tried", "survived", "tests") else v) for k, v in r.items()}
                    for r in read_csv(RESULTS / "reliability" / "table.csv")], "table.csv is not the junit's"
    assert all(r["outcome"] == "passed" for r in rows), rows
    return {r["fault"]: [f"{r['tried']:,}", f"{r['survived']:,}", str(r["tests"]), r["what"]] for r in rows}


SUMMARY = Place("README.md", "What the studies found")
SUMMARY_HEADER = ("study", "plain RL", "MPR-NoRS", "MPR-RS", "best other baseline", "not learned")


def _summary_rows() -> dict:
    """One row per study of docs/results.md: its plain learner, the two MPR variants, the best of the other
    learned baselines by mean, and the best policy that is not learned."""
    fixed = {"push": f"{float(push_baselines()['target', 0.5]['head_for_target']):.2f} (scripted)",
             "keep": f"{float(keep_baselines()[0.1]['feedback']):.2f} (feedback law)",
             "football_v2": f"+{fb('v2', 'idle', 'pi_3..pi_9', 'reward_per_episode'):.2f} (stands still)"}
    rows = {}
    studies = (("push", "Push", "dqn"), ("keep", "Keep", "ppo"), ("football_v2", "Football", "ppo"))
    for study, name, plain in studies:
        s = summary(study)
        others = [m for m in s if m != plain and "mpr" not in m]
        best = max(others, key=lambda m: s[m][0])
        rows[name] = [pm(*s[plain]), pm(*s[f"{plain}+mpr-nors"]), pm(*s[f"{plain}+mpr-rs"]),
                      f"{best} {pm(*s[best])}", fixed[study]]
    return rows


CHECKS = [
    # ---- docs/reproduction.md: the oracle bound
    Text("summary-oracle", Place("README.md", "What the studies found"),
         "told the opponent, DQN gains {push_gain:.2f} [{push_lo:.2f}, {push_hi:.2f}] on Push, so no "
         "opponent model can gain there at this budget; PPO gains {keep_gain:.2f} on Keep ({keep_seeds} "
         "oracle seeds), of which MPR-NoRS captures {keep_nors:.2f} and, with d2 normalised, "
         "{keep_d2max:.2f}. At 4x the budget on Push the told DQN gains {long_gain:.2f}",
         _oracle_values, "results/reproduction/push.csv, results/reproduction/keep.csv"),
    Text("reproduction-keep-text", REPRODUCTION["keep"],
         "by {keep_gain:.2f} [{keep_lo:.2f}, {keep_hi:.2f}], and beats the best memoryless feedback law",
         _oracle_values, "results/reproduction/keep.csv"),
    Text("reproduction-keep-captured", REPRODUCTION["keep"],
         "MPR-NoRS captures {keep_nors:.2f} [{nors_lo:.2f}, {nors_hi:.2f}] of the oracle's gain",
         _oracle_values, "results/reproduction/keep.csv"),
    Text("reproduction-keep-d2max", REPRODUCTION["keep"],
         "With d2 normalised, MPR-NoRS captures {keep_d2max:.2f} [{d2max_lo:.2f}, {d2max_hi:.2f}]",
         _oracle_values, "results/reproduction/keep.csv"),
    Text("reproduction-keep-rs", REPRODUCTION["keep"], "(captured {keep_rs:.2f})", _oracle_values,
         "results/reproduction/keep.csv"),
    Text("reproduction-keep-oracle-use", REPRODUCTION["keep"],
         "it loses {test_lo:.2f} to {test_hi:.2f} against the test opponents and {train_lo:.2f} to "
         "{train_hi:.2f} against the training ones, on which it scores {trained_lo:.2f} to {trained_hi:.2f}",
         lambda: _freezing_costs("keep_oracle_representation_use.csv"),
         "results/keep_oracle_representation_use.csv"),
    Text("reproduction-push-d2max-use", Place("docs/reproduction.md", "The representation's scale"),
         "changes their return by {test_lo:.2f} to {test_hi:.2f} against the test defender and "
         "{train_lo:.2f} to {train_hi:.2f} against the training ones",
         lambda: _freezing_costs("push_d2max_representation_use.csv"),
         "results/push_d2max_representation_use.csv"),
    Text("reproduction-push-z-layernorm-use", Place("docs/reproduction.md", "The representation's scale"),
         "freezing changes their return by {test_lo:.2f} to {test_hi:.2f} against the test defender and "
         "{train_lo:.2f} to {train_hi:.2f} against the training ones",
         lambda: _freezing_costs("push_z_layernorm_representation_use.csv"),
         "results/push_z_layernorm_representation_use.csv"),
    Text("reproduction-push-200k", REPRODUCTION["push_200k"],
         "Told d, DQN ends at {long_oracle:.2f} against plain DQN's {long_plain:.2f} ({long_seeds} seeds "
         "each): a gain of {long_gain:.2f} [{long_lo:.2f}, {long_hi:.2f}]", _oracle_values,
         "results/reproduction/push_200k.csv"),
    Text("bag-kill", Place("docs/bags.md", "Bags"), "Measured with {fast_kills} kills at each rate",
         _bag_kill_values, "results/bench_bag_kill.csv"),
    Text("bag-kill-lost", Place("docs/bags.md", "Bags"),
         "at most {fast_lost} messages / {fast_s:.2f} s lost at 1,000 steps/s and {slow_lost} / "
         "{slow_s:.2f} s at 31 steps/s", _bag_kill_values, "results/bench_bag_kill.csv"),
    Text("reproduction-football-oracle", REPRODUCTION["football"],
         "Told the shooter's previous action, PPO ends at {oracle:.2f} against plain PPO's "
         "{plain:.2f}: a gain of {gain:.2f} [{lo:.2f}, {hi:.2f}] over 5 seeds, not resolved, so no "
         "captured fraction can be read. The told goalkeeper's policy entropy ends at "
         "{ent_lo:.3f}-{ent_hi:.3f} in all {runs} runs, the uniform {uniform:.3f}", _football_oracle_values,
         "results/reproduction/football.csv, results/football_oracle/runs/*/seed_*/metrics.csv"),
    Text("reproduction-football-keep-schedule", REPRODUCTION["football_keep_schedule"],
         "entropy ends at {ent_lo:.2f}-{ent_hi:.2f} in the {runs} runs (uniform is 2.485), so these "
         "goalkeepers do learn something; but told the shooter's previous action, PPO ends at {oracle:.2f} "
         "against plain PPO's {plain:.2f} ({seeds} seeds each: a gain of {gain:.2f} [{lo:.2f}, {hi:.2f}], "
         "not resolved), and standing still ({idle:.2f}) beats both", _football_keep_schedule_values,
         "results/reproduction/football_keep_schedule.csv, "
         "results/football_oracle_more_updates/runs/*/seed_*/metrics.csv"),
    Text("reproduction-football-keep-schedule-mpr", REPRODUCTION["football_keep_schedule"],
         "PPO+MPR-NoRS ends at {mpr:.2f} [{mpr_lo:.2f}, {mpr_hi:.2f}], below both",
         _football_keep_schedule_values, "results/reproduction/football_keep_schedule.csv"),
    Text("reproduction-push-200k-held", REPRODUCTION["push_200k"],
         "scores {held_train:.2f} against the training defenders, where plain DQN scores {plain_train:.2f} "
         "under the same protocol; told the true d, it gains {train_lo:.2f} to {train_hi:.2f} more per seed. "
         "Against the unseen d = 0.5 the held value (0.54) is nearly the truth, so that column says little "
         "({held_test:.2f} held, {plain_test:.2f} plain). So being told the opponent *while learning* is "
         "most of what the oracle is worth on Push: a policy trained with d, then denied it, still beats "
         "plain DQN by {held_gain:.2f} on the training defenders "
         "(the true d adds {train_add:.2f} on average)",
         lambda: _held_against_plain("push_200k_oracle_representation_use.csv"),
         "results/push_200k_oracle_representation_use.csv"),
    Text("reproduction-push-200k-phi", REPRODUCTION["push_200k"],
         "At 200,000 steps DPIQN ends at {d:.2f} [{d_lo:.2f}, {d_hi:.2f}] over {d_seeds} seeds, above the "
         "told DQN's {oracle:.2f} in {d_above} of them, and MPR-NoRS at {n:.2f} [{n_lo:.2f}, {n_hi:.2f}] "
         "({n_seeds} seeds) and MPR-RS at {r:.2f} [{r_lo:.2f}, {r_hi:.2f}] ({r_seeds} seeds), below plain "
         "DQN's {plain:.2f}: of the oracle's gain they capture {n_captured:.2f} [{n_captured_lo:.2f}, "
         "{n_captured_hi:.2f}] and {r_captured:.2f} [{r_captured_lo:.2f}, {r_captured_hi:.2f}], less than "
         "nothing. A run with phi takes {wall_median} s on a core here (the median of its {runs} runs, "
         "{wall_lo} to {wall_hi} s", _push_200k_phi_values,
         "results/reproduction/push_200k.csv, results/push_200k/runs/*/seed_*/result.json"),
    Text("reproduction-push-200k-phi-use", REPRODUCTION["push_200k"],
         "DPIQN's policy lives on its representation (against the test defender {d_test:.2f} as trained "
         "and {d_test_frozen_z:.2f} frozen, means over its {d_played} seeds; {d_train:.2f} and "
         "{d_train_frozen_z:.2f} against the training ones), MPR-NoRS's does not (freezing z costs it "
         "{n_test_cost_lo:.2f} to {n_test_cost_hi:.2f} per seed against the test defender and "
         "{n_train_cost_lo:.2f} to {n_train_cost_hi:.2f} against the training ones: a negative cost is a "
         "gain), and MPR-RS's acts on z in some seeds and not in others ({r_test_cost_lo:.2f} to "
         "{r_test_cost_hi:.2f}; {r_train_cost_lo:.2f} to {r_train_cost_hi:.2f}), without scoring better for "
         "it", _push_200k_phi_values, "results/push_200k_representation_use.csv"),
    Text("summary-push-200k-phi", Place("README.md", "What the studies found"),
         "With phi at 4x the budget, DPIQN ends past the oracle ({d:.2f} against {oracle:.2f}, {d_seeds} "
         "seeds) and both MPR variants below plain DQN (captured {n_captured:.2f} and {r_captured:.2f}, "
         "{n_seeds} seeds)",
         _push_200k_phi_values, "results/reproduction/push_200k.csv"),
    Table("reliability", RELIABILITY, RELIABILITY_HEADER, _reliability_rows,
          "results/reliability/junit.xml (tools/reliability_report.py)"),
    Text("bench-recorder-cost", BENCHMARKS,
         "the recorder's CPU per message, {rate} msg/s on 4 robots' 28 topics, medians of {rounds} "
         "alternating rounds: SingleThreadedExecutor {single:.0f} us ({share_single:.0f}% of a core), "
         "EventsExecutor {events:.0f} us ({share:.0f}%) with the middleware's time stamps and {receive:.0f} "
         "us with its own clock: {ratio:.1f}x less. SIGSTOPped for {stall} s: {lost_single} of {sent} "
         "lost on the SingleThreadedExecutor, {lost_events} on the EventsExecutor", _recorder_cost_values,
         "results/bench_recorder_cost.csv"),
    Text("bench-ray-overhead", BENCHMARKS,
         "alternating; not niced, load average {load:.1f} at the start: the fleet soak had just ended); "
         "the study `--methods dqn --seeds 0,1,2,3 --total-steps 20000`, local pool of 2 vs `--ray "
         "local:2` (cluster start counted; {n_studies} pairs, load average {study_load:.1f} at the "
         "start), and the same with runs of 100,000 steps ({n_longs} pairs) | Ray's overhead per run: "
         "median {run:+.3f} (pairs {runs}): a run reports its steps to the progress bar once a second "
         "(`PROGRESS_EVERY_S`), not after every iteration, which on Ray was an actor call each; runs per "
         "hour on Ray / local pool: median {study:.3f} ({studies}) on the studies of about {study_s:.0f} "
         "s and {long:.3f} ({longs}) on those of about {long_s:.0f} s. Before, {before_study:.3f} and "
         "{before_long:.3f}", _ray_overhead_values,
         "results/bench_ray_overhead.csv, results/bench_ray_overhead_before.csv"),
    Text("bench-cold-work", GRAPH_HOPS,
         "and the Push env's step {env_warm:.0f} us in a loop but {env_ratio:.2f}x that when the loop sleeps "
         "0.6 ms between steps (phi's step {phi_ratio:.2f}x), as each process of the lockstep does between "
         "its turns; with the idle CPUs held in polling idle the same sleeps cost {env_poll:.2f}x and "
         "{phi_poll:.2f}x", _cold_work_values, "results/bench_cold_work.csv"),
    Table("graph-hops", GRAPH_HOPS, GRAPH_HOPS_HEADER, _graph_hops_rows,
          "results/bench_graph_hops.csv (bench/graph_hops.py)"),
    Text("bench-graph-steps", BENCHMARKS,
         "separate processes on the EventsExecutor {ratio_events_vs_single:.2f}x the ping-pong on rclpy's "
         "default executor (rounds {ratio_events_vs_single_rounds}) and {ratio_events_vs_ring_single:.2f}x "
         "the ring ({ratio_events_vs_ring_single_rounds}); composed {ratio_composed_vs_single:.2f}x the "
         "ping-pong "
         "({ratio_composed_vs_single_rounds}); against the same graph of the code before this round "
         "(--peer-ref cc95291, in the same rounds) {ratio_events_vs_peer:.2f}x separate "
         "({ratio_events_vs_peer_rounds}) and {ratio_composed_vs_peer:.2f}x composed "
         "({ratio_composed_vs_peer_rounds}). Like for like, EventsExecutor peers: "
         "{ratio_events_vs_events:.2f}x the ping-pong, {ratio_events_vs_ring_events:.2f}x the ring",
         _graph_steps_values, "results/bench_graph_steps.csv"),
    Text("bench-graph-poll-idle", GRAPH_HOPS,
         "the rounds scatter as widely as before: separate processes {ratio_events_vs_single:.2f}x the "
         "ping-pong (rounds {ratio_events_vs_single_rounds}), {ratio_events_vs_ring_single:.2f}x the ring "
         "({ratio_events_vs_ring_single_rounds}), composed {ratio_composed_vs_single:.2f}x the ping-pong "
         "({ratio_composed_vs_single_rounds}), medians of {rounds} rounds (the host took "
         "{steal_lo:.1f}-{steal_hi:.1f}% of the CPU time). With the idle CPUs held in polling idle "
         "({rounds_poll} rounds) the ping-pong runs {ping_pong_single_round_trips_s_gain:.2f}x as fast "
         "({ping_pong_single_round_trips_s:,.0f} to {ping_pong_single_round_trips_s_poll:,.0f} round "
         "trips/s, medians), the graph {graph_events_steps_s_gain:.2f}x separate and "
         "{graph_composed_steps_s_gain:.2f}x composed, so the ratios fall: "
         "{ratio_events_vs_single_poll:.2f}x, {ratio_events_vs_ring_single_poll:.2f}x and "
         "{ratio_composed_vs_single_poll:.2f}x",
         _graph_poll_idle_values, "results/bench_graph_steps_poll_idle.csv"),
    Table("fleet-soak", FLEET, FLEET_SOAK_HEADER, _fleet_soak_rows,
          "results/bench_fleet_soak*/summary.csv (bench/fleet_soak.py)"),
    Text("fleet-encoder-sources", FLEET,
         "at 1 robot the shared encoder's p50 is {p501:.2f}x and its p99 {p991:.2f}x (the same work, one "
         "process each, so noise); at 4 robots its p50 is {p504:.2f}x and its p99 {p994:.2f}x; at 16 its p50 "
         "is {p5016:.2f}x and its p99 {p9916:.2f}x", _encoder_sources_values,
         "results/bench_encoder_sources.csv"),
    Text("reproduction-push-gain", REPRODUCTION["push"],
         "ends where plain DQN ends (gain {push_gain:.2f}, interval [{push_lo:.2f}, {push_hi:.2f}])",
         _oracle_values, "results/reproduction/push.csv"),
    *(Table(f"reproduction-{name}", place, REPRODUCTION_HEADER, lambda name=name: _reproduction_rows(name),
            f"results/reproduction/{name}.csv (tools/reproduction_report.py)")
      for name, place in REPRODUCTION.items()),
    # ---- the README's summary of the three studies
    Table("summary-table", SUMMARY, SUMMARY_HEADER, _summary_rows,
          "results/{push,keep,football_v2}/summary.csv, results/push_baselines.csv, "
          "results/keep_baselines.csv, results/football_baselines.csv"),
    # ---- the graph: Keep's phi trained offline
    Text("keep-offline-fit", GRAPH, "the rank correlation of representation distances with d2 is "
         "{before:.2f} +- {before_std:.2f} before and {after:.2f} +- {after_std:.2f} after 100 epochs "
         "(mean +- std over {n} seeds; it rises in {rose} of {n})", _keep_offline_values,
         "results/keep_offline/summary.json"),
    # ---- Push
    Table("push-table", PUSH, ("method", "final test reward"),
          lambda: {**study_rows("push", ("final test reward",)),
                   "scripted, not learned: head for the target and brake":
                       [f2(float(push_baselines()["target", 0.5]["head_for_target"]))]},
          "results/push/summary.csv, results/push_baselines.csv"),
    Text("push-baselines", PUSH, "a uniformly random attacker scores {random:.1f}, the best constant action "
         "({constant_action}) {constant:.1f}, and a scripted attacker that heads for the target and brakes "
         "{head:.1f}, better than every learner", _push_text_values, "results/push_baselines.csv"),
    Claim("push: the scripted attacker beats every learner", _push_baseline_beats_learners,
          "results/push_baselines.csv, results/push/summary.csv"),
    Text("push-gap", PUSH, "DPIQN is best, by {gap_lo:.1f} to {gap_hi:.1f} over the others",
         _push_text_values,
         "results/push/summary.csv"),
    Text("push-mds", PUSH, "training centroids (`mds_distances.json`) are {mds}", _push_text_values,
         "results/push/mds_distances.json"),
    Text("push-uniform", PUSH, "every method ended at +{uniform_lo:.1f} to +{uniform_hi:.1f}",
         _push_text_values,
         "results/push_uniform_start/summary.csv"),
    Text("push-uniform-d2max", PUSH, "MPR-NoRS scored {d2max}", _push_text_values,
         "results/push_uniform_start_d2max/summary.csv"),
    Text("push-wall", PUSH, "the log in `results/push.log`; {minutes:.0f} min on 2 cores", _push_text_values,
         "results/push/timing.csv"),
    Text("push-start", CHOICES, "heading straight for the target scores +{uniform:.1f} against an "
         "MPE-started d = 0.5 defender but {target:.1f} against a guarding one",
         lambda: {"uniform": float(push_baselines()["uniform", 0.5]["head_for_target"]),
                  "target": float(push_baselines()["target", 0.5]["head_for_target"])},
         "results/push_baselines.csv"),
    # ---- Keep
    Table("keep-table", KEEP, ("method", "final test reward", "per seed", "peak of the mean curve"),
          lambda: {**study_rows("keep", ("final test reward", "per seed", "peak of the mean curve")),
                   **study_rows("keep_d2max", ("final test reward", "per seed", "peak of the mean curve"),
                                lambda m: f"{m}, d2 normalised (ablation, results/keep_d2max/)")},
          "results/keep/, results/keep_d2max/ (summary.csv, runs/*/seed_*/result.json and metrics.csv)"),
    Text("keep-baselines", KEEP, "doing nothing scores {nothing:.1f}, the best memoryless feedback law "
         "{feedback:.1f}, a keeper that knows the pull and cancels it {oracle:.1f}.", _keep_text_values,
         "results/keep_baselines.csv"),
    Text("keep-tie", KEEP, "MPR-NoRS ties PPO ({ppo_nors:.2f} apart", _keep_text_values,
         "results/keep/summary.csv"),
    Text("keep-best-run", KEEP, "MPR-RS has the best single run ({best_run:.2f}, seed {best_run_seed})",
         _keep_text_values, "results/keep/runs/*/seed_*/result.json"),
    Text("keep-use-nors", KEEP, "MPR-NoRS loses at most {nors_test:.1f} on test and {nors_train:.2f} on the "
         "training opponents", _keep_text_values, "results/keep_representation_use.csv"),
    Text("keep-use-rs", KEEP, "MPR-RS seed 0 loses {rs0_test:.1f} on test and {rs0_train:.1f} on the "
         "training opponents ({rs0_train_z:.2f} vs {rs0_frozen:.2f})", _keep_text_values,
         "results/keep_representation_use.csv"),
    Text("keep-use-d2max", KEEP, "freezing it costs {d2max_lo:.1f}-{d2max_hi:.1f} on the test opponents",
         _keep_text_values, "results/keep_d2max_representation_use.csv"),
    Text("keep-d2max", KEEP, "the final test reward is {d2max} against PPO's {ppo}: better in every seed",
         _keep_text_values, "results/keep_d2max/summary.csv, results/keep/summary.csv"),
    Claim("keep: d2-normalised MPR-NoRS better than PPO in every seed", _d2max_better_in_every_seed,
          "results/keep*/runs/*/seed_*/result.json"),
    Text("keep-d2max-wall", KEEP, "results/keep_d2max`, {d2max_minutes:.1f} min wall for 5 runs",
         _keep_text_values,
         "results/keep_d2max/timing.csv"),
    Text("keep-mds", KEEP, "centroids {mds_lo:.4f}-{mds_hi:.4f} apart against a spread of {spread_lo:.4f}-"
         "{spread_hi:.4f} around each", _keep_text_values, "results/keep/mds_distances.json"),
    Text("keep-mds-pairs", KEEP, "(45, 1, 0.5) and (0, 1, 0.3) are the closest pair ({p45_0}); the unseen "
         "(-45, 1, 0.5) lies nearest (0, 1, 0.3) ({pm45_0}) and (-90, 1.5, 0.7) ({pm45_m90}), between them, "
         "as in the paper; (90, 1, 0.4) is nearest (45, 1, 0.5) ({p90_45}) but not near (170, 2, 1) "
         "({p90_170}); (0, 1, 1) is nearest (-45, 1, 0.5) and (0, 1, 0.3) ({p01_m45}, {p01_0})",
         _keep_text_values,
         "results/keep/mds_distances.json"),
    Table("keep-masses", CHOICES, ("ball mass", "doing nothing",
                                   "best memoryless feedback law (force = -k x - c v, grid)",
                                   "knowing and cancelling the pull"),
          lambda: {label: [keep_baselines()[m][k] for k in ("nothing", "feedback", "oracle")]
                   for m, label in ((1.0, "1 (MPE)"), (0.1, "0.1 (ours)"))},
          "results/keep_baselines.csv"),
    Text("keep-masses-gap", CHOICES, "so the {gap:.1f} between the feedback law and the oracle",
         _keep_text_values,
         "results/keep_baselines.csv"),
    # ---- Football
    Table("football-table", FOOTBALL, ("method", "final test reward", "per seed"), _football_rows,
          "results/football_v2/ (summary.csv, runs/*/seed_*/result.json), results/football_baselines.csv"),
    Text("football-ppo", FOOTBALL, "Appendix D's PPO ({updates} updates of batch {batch} and {enc_updates} "
         "encoder updates of batch {enc_batch} per {num_envs} episodes, learning rate {lr}). Two settings "
         "the paper does not give (`config.json`, `ppo`; `envs.builtin.football_ppo_config`): the "
         "goalkeeper's policy loss has an entropy bonus of {entropy_coef:g} (`entropy_coef`; Keep's PPO has "
         "none), and phi's episode buffer keeps the last {buffer} episodes (`buffer_episodes`, "
         "{collections} collections of {num_envs}).", _football_text_values,
         "results/football_v2/config.json"),
    Text("football-protocol", FOOTBALL, "is tested every {test_every} steps on {test_episodes} episodes, one "
         "against each test shooter pi_3 .. pi_9, with its most probable action. Final test reward = the "
         "moving average of the last {ma} tests ({ma_episodes} episodes) at {steps} steps",
         _football_text_values,
         "results/football_v2/config.json"),
    Text("football-idle", FOOTBALL, "A goalkeeper that stands still scores +{idle:.2f} per episode, above "
         "every learned goalkeeper (the best, {best}, {best_mean:.2f}): it concedes "
         "{idle_lo:.2f}-{idle_hi:.2f} goals a round against the test shooters, a uniformly random one "
         "{random_lo:.2f}-{random_hi:.2f}, the pool's own goalkeepers {gk_lo:.2f}-{gk_hi:.2f} "
         "({rounds_lo:.1f}-{rounds_hi:.1f} rounds an episode)",
         _football_text_values, "results/football_baselines.csv, results/football_v2/summary.csv"),
    Text("football-entropy", FOOTBALL, "the policy's entropy ends at {ent_lo:.2f}-{ent_hi:.2f} in all {runs} "
         "runs, every method, of the uniform {uniform:.3f}", _football_text_values,
         "results/football_v2/runs/*/seed_*/metrics.csv"),
    Text("football-scatter", FOOTBALL, "the per-seed rewards scatter from {seed_lo:.1f} to +{seed_hi:.1f}",
         _football_text_values, "results/football_v2/runs/*/seed_*/result.json"),
    Text("football-mds", FOOTBALL, "the 10 shooters' centroids lie {mds_lo:.3f}-{mds_hi:.3f} apart against a "
         "spread of {spread_lo:.3f}-{spread_hi:.3f} around each", _football_text_values,
         "results/football_v2/mds_distances.json"),
    Text("football-first-pool", FOOTBALL, "the same study gave {first}, with d2", _football_text_values,
         "results/football/summary.csv"),
    Text("football-first-idle", FOOTBALL, "standing still scored +{first_idle:.2f} per episode against that "
         "pool's test shooters", _football_text_values, "results/football_baselines.csv"),
    Text("football-more-updates", FOOTBALL, "the entropy falls to {more_ppo:.2f} (PPO) and {more_nors:.2f} "
         "(PPO+MPR-NoRS), and the final test reward is {more_ppo_r:.2f} (PPO) and {more_nors_r:.2f} "
         "(PPO+MPR-NoRS)", _football_text_values, "results/football_more_updates/"),
    Text("football-wall", FOOTBALL, "then {late_runs} in {minutes:.0f} min, `timing.csv`",
         _football_text_values,
         "results/football_v2/timing.csv"),
    # ---- the shooter pool
    Table("pool-v1-table", POOL, ("shooter", "idle", "random", "gk_0", "gk_5", "gk_9"),
          lambda: diversity_rows("football_pool"), "results/football_pool/diversity.csv", index=0),
    Table("pool-v2-table", POOL, ("shooter", "idle", "random", "gk_0", "gk_5", "gk_9"),
          lambda: diversity_rows("football_pool_v2"), "results/football_pool_v2/diversity.csv", index=1),
    Text("pool-v1-idle", POOL, "against the idle goalkeeper from {v1_idle_lo:.2f} to {v1_idle_hi:.2f}",
         _pool_text_values, "results/football_pool/diversity.csv"),
    Text("pool-v1-d2", POOL, "d2 between different shooters is {v1_mean:.3f} on average (range {v1_lo:.3f}-"
         "{v1_hi:.3f}), between two independent 6-episode samples of the same shooter {v1_noise:.3f}",
         _pool_text_values, "results/football_pool/report.json"),
    Text("pool-v2-d2", POOL, "d2 between different shooters is {v2_mean:.3f} on average (range {v2_lo:.3f}-"
         "{v2_hi:.3f}) against a noise floor of {v2_noise:.3f} (two samples of one shooter), {v2_ratio:.1f}x "
         "where the first pool had {v1_ratio:.2f}x", _pool_text_values,
         "results/football_pool/report.json, results/football_pool_v2/report.json"),
    Text("pool-v2-training", POOL, "The shooters' action entropy fell to {ent_lo:.2f}-{ent_hi:.2f} (of 2.40; "
         "the first pool 2.33-2.38), and each scores {goal_lo:.2f}-{goal_hi:.2f} per round against its own "
         "co-trained goalkeeper", _pool_text_values, "results/football_pool_v2/pool/pool.json"),
    Text("pool-v2-wall", POOL, "{wall_lo:.0f}-{wall_hi:.0f} s per pair", _pool_text_values,
         "results/football_pool_v2/pool/pool.json"),
    Text("pool-v2-moving", POOL, "against the random and the pool's goalkeepers the v2 shooters score "
         "{moving_lo:.2f}-{moving_hi:.2f} a round, against one that stands still {idle_lo:.2f}-{idle_hi:.2f}",
         _pool_text_values, "results/football_pool_v2/diversity.csv"),
    Claim("pool v2: pi_0 against gk_5 is the only pair below idle", _pool_exceptions,
          "results/football_pool_v2/diversity.csv"),
    # ---- readouts of the shipped and the offline checkpoint (tools/push_readouts.py, mpr_graph logs)
    Text("push-readout", PUSH, "reads d = 0.5 as d = 0.3 or d = 0.75 in {shipped_n} of {shipped_of} episodes "
         "and names the training opponent with a balanced accuracy of {shipped_ba:.2f} (chance 0.25)",
         _readout_values, "results/readouts/shipped.json"),
    Text("graph-readout", READOUT, "d=0.75 in {g75}, d=0.3 in {g3}, d=1 in {g1}, d=0.1 in {g01} episodes, "
         "i.e. 0.3 or 0.75 in {g_n} of {g_of} (in process over {shipped_of} episodes: {shipped_n},",
         _readout_values, "results/readouts/graph_shipped_d05.log, results/readouts/shipped.json"),
    Text("offline-fit", BAGS, "loss {loss0:.2f} -> {loss1:.2f}; rank correlation of embedding distances with "
         "d2 {corr0:.2f} for the start checkpoint (the shipped one), {corr1:.2f} after. The 10 held-out "
         "d = 0.5 episodes of `push_test` are nearest to d=0.3 ({held3}), d=0.1 ({held01}), "
         "d=0.75 ({held75})",
         _readout_values, "results/bags/offline/checkpoint.json"),
    Text("offline-graph", BAGS, "mean return {o_mean:.2f}): the nearest known opponent (majority of the last "
         "10 steps) is d=0.3 in {o3}, d=0.75 in {o75}, d=1 in {o1} and d=0.1 in {o01} episode, i.e. 0.3 or "
         "0.75 in {o_n} of {o_of} (in process over {offline_of} episodes: {offline_n}, balanced accuracy on "
         "the training defenders {offline_ba:.2f};", _readout_values,
         "results/bags/offline_graph_d05.log, results/readouts/offline.json"),
]


# ---------------------------------------------------------------- the tests

@pytest.mark.parametrize("check", CHECKS, ids=[c.name for c in CHECKS])
def test_readme_figure_is_what_the_results_give(check):
    errors = check.errors(documents())
    assert not errors, "the documents and results/ disagree:\n" + "\n".join(errors)


def test_every_result_table_of_the_results_sections_is_checked():
    """A new table in a results section must be tied to its files (an entry of CHECKS)."""
    texts = documents()
    checked = {(c.section, c.header, c.index) for c in CHECKS if isinstance(c, Table)}
    for place in (PUSH, KEEP, FOOTBALL, POOL, SUMMARY, *REPRODUCTION.values()):
        seen: dict = {}
        for t in tables(section(texts[place.doc], place.title)):
            header = tuple(t[0])
            index = seen[header] = seen.get(header, -1) + 1
            if place == POOL and header[0] != "shooter":
                continue
            assert (place, header, index) in checked, \
                f"{place}: table ({' | '.join(header)}) is not tied to results/ in CHECKS"


STUDIES = sorted(p.parent.name for p in RESULTS.glob("*/summary.csv") if (p.parent / "runs").is_dir())


@pytest.mark.parametrize("study", STUDIES)
def test_summary_is_the_population_std_of_the_runs(study):
    """summary.csv = mean and population std (numpy's ddof=0) of runs/*/result.json, and each result.json's
    final return = the last moving average of its metrics.csv."""
    for method, (mean, std) in summary(study).items():
        values = finals(study, method)
        assert mean == pytest.approx(np.mean(values), abs=1e-9), (study, method)
        assert std == pytest.approx(np.std(values, ddof=0), abs=1e-9), (study, method)
        for s, v in zip(finished_seeds(study, method), values):
            assert float(metrics(study, method, s)[-1]["test_return_ma"]) == pytest.approx(v, abs=1e-6)


def test_push_baselines_csv_is_what_the_bench_writes(tmp_path):
    out = tmp_path / "push_baselines.csv"
    subprocess.run([sys.executable, str(ROOT / "bench" / "push_baselines.py"), "--out", str(out)], check=True,
                   capture_output=True, timeout=120)
    fresh, committed = read_csv(out), read_csv(RESULTS / "push_baselines.csv")
    assert [list(r) for r in fresh] == [list(r) for r in committed]
    for a, b in zip(fresh, committed):
        for k in a:
            try:
                assert float(a[k]) == pytest.approx(float(b[k]), abs=2e-3), (k, a, b)
            except ValueError:
                assert a[k] == b[k], (k, a, b)


def test_football_baselines_csv_is_what_the_bench_writes(tmp_path):
    out = tmp_path / "football_baselines.csv"
    subprocess.run([sys.executable, str(ROOT / "bench" / "football_baselines.py"), "--out", str(out)],
                   check=True, capture_output=True, timeout=60)
    assert out.read_text() == (RESULTS / "football_baselines.csv").read_text()


@pytest.mark.parametrize("doc", sorted(documents()))
def test_readme_links_stay_inside_the_repository(doc):
    """Every relative link of the README and docs/ names a file or folder of the repository, and no text
    points at the workplace's shared/ folder (anything a user needs is in the repo)."""
    text, base = documents()[doc], (ROOT / doc).parent
    targets = {t.split("#")[0] for t in re.findall(r"\]\(([^)\s]+)\)", text)}
    bad = sorted(t for t in targets if t and not re.match(r"[a-z]+://", t)
                 and (not (base / t).exists() or not (base / t).resolve().is_relative_to(ROOT)))
    assert not bad, f"{doc} links to paths that are not in the repository: {bad}"
    assert "shared/" not in text, f"{doc} points at shared/, which is not part of the repository"


def test_the_checks_catch_an_edited_figure():
    """The test of the test: a changed table cell, a changed row name and a changed sentence each fail."""
    texts = documents()
    results = texts[RESULTS_MD]
    by_name = {c.name: c for c in CHECKS}
    assert not by_name["push-table"].errors(texts)

    def edited(old: str, new: str) -> dict[str, str]:
        changed = results.replace(old, new, 1)
        assert changed != results, old
        return {**texts, RESULTS_MD: changed}

    errors = by_name["push-table"].errors(edited("| dqn | -10.46 +- 0.46 |", "| dqn | -10.47 +- 0.46 |"))
    assert len(errors) == 1 and "row 'dqn', column 'final test reward'" in errors[0] and "-10.47" in errors[0]
    renamed = edited("| dqn+triplet | -11.56", "| dqn+triplets | -11.56")
    assert len(by_name["push-table"].errors(renamed)) == 2  # no source for the new name; the old one missing
    assert "-21.7" in by_name["push-baselines"].errors(edited("(idle) -21.7,", "(idle) -21.8,"))[0]


def layout_entries(readme: str) -> dict[str, str]:
    """The README's Layout block: {path at the start of an entry: its text, continuation lines included}."""
    block = section(readme, "Layout").split("```")[1]
    entries, current = {}, None
    for line in block.splitlines():
        if line and not line[0].isspace():
            current, _, rest = line.partition(" ")
            entries[current] = rest
        elif current is not None:
            entries[current] += " " + line.strip()
    return entries


def test_layout_lists_every_module():
    """Every module of mpr_ros/ and msg_bridge/ is named in the README's Layout, under its own folder's entry
    (``mpr_ros/nodes/  ... encoder_node.py ...``) or as an entry of its own (``mpr_ros/fit.py``)."""
    entries = layout_entries(README.read_text())
    missing = []
    for path in sorted([*ROOT.glob("mpr_ros/**/*.py"), *ROOT.glob("msg_bridge/**/*.py")]):
        rel = path.relative_to(ROOT)
        if rel.name == "__init__.py" and rel.parent.as_posix() + "/" in entries:
            continue
        folder = rel.parent.as_posix() + "/"
        named = rel.as_posix() in entries or re.search(rf"(?<![\w/]){re.escape(rel.name)}\b",
                                                       entries.get(folder, ""))
        if not named:
            missing.append(rel.as_posix())
    assert not missing, f"README's Layout does not name {missing}"
