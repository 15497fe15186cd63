"""Fixed goalkeepers on 1v1 Football, the scale of the study's returns, in the study's unit (reward per
episode), from the pool reports' goals per round (`python -m mpr_ros.studies.football_pool report`,
diversity.csv).
No engine is run: the report already played 6 episodes of every (shooter, goalkeeper) pairing.

The goalkeeper gets +1 for a round without a goal and -1 for a goal; a round cut by the episode's end scores
nothing, and the report counts only the rounds that ended. So an episode's reward is rounds - 2 x goals, and
a pairing's mean reward per episode is (rounds - 2 goals) / episodes. A set of shooters (the study's test
shooters pi_3 .. pi_9, one test episode each) weighs each shooter alike, as the study's tests do.

Usage: python bench/football_baselines.py [--out results/football_baselines.csv]
"""
import argparse
import csv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POOLS = {"v2": ROOT / "results/football_pool_v2/diversity.csv",  # the shipped pool, "Results: Football"
         "v1": ROOT / "results/football_pool/diversity.csv"}  # the first pool (results/football/)
SETS = {"pi_3..pi_9": [f"pi_{i}" for i in range(3, 10)], "pi_0..pi_2": ["pi_0", "pi_1", "pi_2"]}
FIELDS = ["pool", "goalkeeper", "shooters", "episodes", "rounds", "goals", "goals_per_round_min",
          "goals_per_round_max", "reward_per_episode"]


def baselines(pool: str, diversity_csv: Path) -> list[dict]:
    """One row per (goalkeeper, shooter) and per (goalkeeper, shooter set)."""
    with open(diversity_csv, newline="") as f:
        pairs = {(r["goalkeeper"], r["shooter"]): r for r in csv.DictReader(f)}
    keepers = list(dict.fromkeys(k for k, _ in pairs))
    shooters = list(dict.fromkeys(s for _, s in pairs))
    rows = []
    for keeper in keepers:
        for name, members in [*SETS.items(), *((s, [s]) for s in shooters)]:
            got = [pairs[keeper, s] for s in members]
            episodes, rounds, goals = (sum(int(r[k]) for r in got) for k in ("episodes", "rounds", "goals"))
            per_shooter = [(int(r["rounds"]) - 2 * int(r["goals"])) / int(r["episodes"]) for r in got]
            rates = [int(r["goals"]) / int(r["rounds"]) for r in got]
            rows.append({"pool": pool, "goalkeeper": keeper, "shooters": name, "episodes": episodes,
                         "rounds": rounds, "goals": goals, "goals_per_round_min": round(min(rates), 4),
                         "goals_per_round_max": round(max(rates), 4),
                         "reward_per_episode": round(sum(per_shooter) / len(per_shooter), 4)})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="write the figures to this CSV (afresh)")
    args = parser.parse_args()
    rows = [row for pool, path in POOLS.items() for row in baselines(pool, path)]
    for r in rows:
        if r["shooters"] == "pi_3..pi_9":
            print(f"pool {r['pool']}, goalkeeper {r['goalkeeper']:6s} vs the test shooters: "
                  f"{r['reward_per_episode']:+.2f} per episode ({r['goals']} goals in {r['rounds']} rounds, "
                  f"{r['episodes']} episodes)")
    if args.out:
        with open(args.out, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=FIELDS)
            writer.writeheader()
            writer.writerows(rows)


if __name__ == "__main__":
    main()
