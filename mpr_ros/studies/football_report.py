"""How diverse the shooter pool is: scoring rates against fixed goalkeepers, joint-action heatmaps, d2.

    python -m mpr_ros.studies.football_pool report --pool mpr_ros/data/football_pool \
        --out results/football_pool

Goalkeepers, fixed for the whole report: ``idle`` (never moves: what a shooter scores unopposed),
``random`` (uniform over the 12 actions: the goalkeeper of d2's NoRS estimate) and three goalkeepers of the
pool's own pairs (gk_0, gk_5, gk_9, sampling from their policies). Writes into ``--out``:
    diversity.csv     shooter, goalkeeper, episodes, rounds, goals, goal_rate
    diversity.md      the goal-rate table (rows shooters, columns goalkeepers)
    heatmaps.png      each shooter's 12 x 11 joint-action frequencies against the random goalkeeper
    marginals.png     each shooter's action frequencies against the random goalkeeper
    d2.csv, d2.png    symmetric KL between those tables: the distances MPR would fit, for all 10 shooters
    report.json       the pool, episodes, seed, the command, and d2's noise floor: the symmetric KL between
                      two independent samples of the same shooter (what the study's two pi_0 labels see)
"""
from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import torch

from mpr_ros.checkpoint import atomic_write
from mpr_ros.distance import joint_action_table, kl_d2_matrix
from mpr_ros.envs import football
from mpr_ros.envs.football_shooters import POOL_SIZE, TRAIN_SHOOTERS, load_shooter
from mpr_ros.studies.football_pool_train import load_goalkeeper

KEEPER_POOL_IDS = (0, 5, 9)
NUM_KEEPER_ACTIONS = len(football.GOALKEEPER_ACTIONS)


def _keepers(pool: Path, rng: np.random.Generator) -> dict:
    """Named goalkeepers: obs -> action index."""
    keepers = {"idle": lambda obs: 0, "random": lambda obs: int(rng.integers(NUM_KEEPER_ACTIONS))}
    for i in KEEPER_POOL_IDS:
        learner = load_goalkeeper(i, pool)
        keepers[f"gk_{i}"] = lambda obs, learner=learner: int(learner.act(obs[None], None)[0][0])
    return keepers


def play(match: football.FootballMatch, shooter, keeper, episodes: int, rng: np.random.Generator):
    """(rounds, goals, keeper actions (E*T,), shooter actions (E*T,)) of episodes of one pairing."""
    rounds = goals = 0
    k_actions, s_actions = [], []
    for _ in range(episodes):
        shooter.reset()
        s_obs, k_obs = match.reset(seed=int(rng.integers(2**31)))
        for _ in range(match.config.episode_steps):
            a, b = shooter.act(s_obs), keeper(k_obs)
            s_actions.append(a)
            k_actions.append(b)
            s_obs, k_obs, _, outcome, _ = match.step(a, b)
            if outcome is not None:
                rounds += 1
                goals += outcome == "goal"
    return rounds, goals, np.array(k_actions), np.array(s_actions)


def report(pool: Path, out: Path, episodes: int, seed: int) -> list[dict]:
    torch.set_num_threads(1)
    pool, out = Path(pool), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    match = football.FootballMatch(seed=seed)
    keepers = _keepers(pool, rng)
    rows, tables, self_d2 = [], [], []
    for i in range(POOL_SIZE):
        shooter = load_shooter(i, pool, seed=int(rng.integers(2**31)))
        for name, keeper in keepers.items():
            rounds, goals, k_act, s_act = play(match, shooter, keeper, episodes, rng)
            rows.append({"shooter": f"pi_{i}", "goalkeeper": name, "episodes": episodes, "rounds": rounds,
                         "goals": goals, "goal_rate": round(goals / max(rounds, 1), 4)})
            if name == "random":
                tables.append(joint_action_table(k_act, s_act, NUM_KEEPER_ACTIONS,
                                                 len(football.SHOOTER_ACTIONS)))
                *_, k2, s2 = play(match, shooter, keeper, episodes, rng)  # a second, independent sample
                again = joint_action_table(k2, s2, NUM_KEEPER_ACTIONS, len(football.SHOOTER_ACTIONS))
                self_d2.append(float(kl_d2_matrix(np.stack([tables[-1], again]))[0, 1]))
            print(f"pi_{i} vs {name}: {goals}/{rounds} rounds scored", flush=True)
    match.close()
    with open(out / "diversity.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    names = list(keepers)
    lines = ["| shooter | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for i in range(POOL_SIZE):
        rates = {r["goalkeeper"]: r["goal_rate"] for r in rows if r["shooter"] == f"pi_{i}"}
        role = "train" if i in TRAIN_SHOOTERS else "test"
        lines.append(f"| pi_{i} ({role}) | " + " | ".join(f"{rates[n]:.2f}" for n in names) + " |")
    intro = (f"Goal rate (goals per round) of each shooter against each goalkeeper, {episodes} episodes of "
             f"150 steps per pairing.\n\n")
    (out / "diversity.md").write_text(intro + "\n".join(lines) + "\n")
    tables = np.stack(tables)
    d2 = kl_d2_matrix(tables)
    between = d2[np.triu_indices(len(d2), 1)]
    noise = {"same_shooter_d2": [round(x, 4) for x in self_d2],
             "same_shooter_d2_mean": round(float(np.mean(self_d2)), 4),
             "between_shooters_d2_mean": round(float(between.mean()), 4),
             "between_shooters_d2_range": [round(float(between.min()), 4), round(float(between.max()), 4)]}
    with open(out / "diversity.md", "a") as f:
        f.write(f"\nd2 (symmetric KL of the joint-action tables against the random goalkeeper, {episodes} "
                f"episodes each): between different shooters {noise['between_shooters_d2_mean']:.3f} on "
                f"average (range {between.min():.3f}-{between.max():.3f}); between two independent samples "
                f"of the same shooter {noise['same_shooter_d2_mean']:.3f} (the noise floor).\n")
    np.savetxt(out / "d2.csv", d2, delimiter=",", fmt="%.4f",
               header=",".join(f"pi_{i}" for i in range(len(d2))), comments="")
    _plots(out, tables, d2)
    meta = {"pool": str(pool), "episodes": episodes, "seed": seed, "goalkeepers": names, **noise,
            "command": "python -m mpr_ros.studies.football_pool " + " ".join(sys.argv[1:])}
    atomic_write(out / "report.json", lambda tmp: Path(tmp).write_text(json.dumps(meta, indent=2)))
    return rows


def _plots(out: Path, tables: np.ndarray, d2: np.ndarray) -> None:
    from mpr_ros import plots  # matplotlib only when drawing
    plt = plots.plt
    fig, axes = plt.subplots(2, 5, figsize=(16, 6.8))
    for i, (ax, table) in enumerate(zip(axes.ravel(), tables)):
        ax.imshow(table / table.sum(), cmap="viridis")
        role = "train" if i in TRAIN_SHOOTERS else "test"
        ax.set_title(f"pi_{i} ({role})", fontsize=9)
        ax.set_xticks(range(len(football.SHOOTER_ACTION_LABELS)))
        ax.set_xticklabels(football.SHOOTER_ACTION_LABELS, rotation=90, fontsize=5)
        ax.set_yticks(range(NUM_KEEPER_ACTIONS))
        ax.set_yticklabels(football.GOALKEEPER_ACTION_LABELS, fontsize=5)
    fig.suptitle("joint-action frequencies (goalkeeper uniformly random x shooter), per shooter")
    fig.tight_layout()
    fig.savefig(out / "heatmaps.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(9, 3.8))
    marginals = tables.sum(axis=1) / tables.sum(axis=(1, 2))[:, None]
    width = 0.8 / len(marginals)
    for i, m in enumerate(marginals):
        ax.bar(np.arange(len(m)) + i * width, m, width, label=f"pi_{i}")
    ax.set_xticks(np.arange(marginals.shape[1]) + 0.4)
    ax.set_xticklabels(football.SHOOTER_ACTION_LABELS, rotation=30, fontsize=7)
    ax.set_ylabel("frequency")
    ax.set_title("each shooter's actions against the random goalkeeper", fontsize=9)
    ax.legend(fontsize=6, ncol=5)
    fig.tight_layout()
    fig.savefig(out / "marginals.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5.5, 4.8))
    im = ax.imshow(d2, cmap="magma")
    ax.set_xticks(range(len(d2)))
    ax.set_yticks(range(len(d2)))
    ax.set_xticklabels([f"pi_{i}" for i in range(len(d2))], fontsize=7)
    ax.set_yticklabels([f"pi_{i}" for i in range(len(d2))], fontsize=7)
    fig.colorbar(im, ax=ax, label="symmetric KL of joint-action tables")
    ax.set_title("d2 between the pool's shooters (random goalkeeper)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "d2.png", dpi=110)
    plt.close(fig)
