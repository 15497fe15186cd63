"""1v1 Football on gfootball: steps/s and time per round reset of each engine option, as ratios to default.

The default configuration is what gfootball.env.create_environment gives for our scenario with both players
controlled: representation 'extracted' behind its gym wrappers, a round reset by its reset(). Each other row
changes one thing, measured in the same process. FootballMatch (mpr_ros.envs.football) is the one chosen:
the engine core stepped directly (not gfootball's FootballEnv, which deep-copies the observation for
each agent), raw observations cut down to the 14-number vectors and mirrored for the goalkeeper by us.

Steps/s include the round resets, as training sees them: random actions of the two action sets, a round
ends on the engine's done or after 30 steps (FootballMatch: by its rules).

Usage: python bench/football_steps.py [--steps 1500] [--resets 60] [--rebuilds 3] [--seed 0]
                                      [--out results/bench_football_steps.csv]
"""
import argparse
import csv
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

# Run as a plain script from a source checkout, where mpr_ros need not be installed.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mpr_ros.envs import football  # noqa: E402
from mpr_ros.envs.football import (GOALKEEPER_ACTIONS, SHOOTER_ACTIONS, FootballConfig,  # noqa: E402
                                   FootballMatch, FootballNotInstalledError)

ROUND_STEPS = FootballConfig().round_steps


def gym_env(representation: str, physics_steps_per_frame: int = 10):
    import gfootball.env as gf
    football._register_scenario()
    return gf.create_environment(
        env_name=football.SCENARIO, representation=representation, render=False,
        number_of_left_players_agent_controls=1, number_of_right_players_agent_controls=1,
        other_config_options={"physics_steps_per_frame": physics_steps_per_frame})


def steps_gym(env, steps: int, seed: int) -> tuple[float, float]:
    """(steps/s of step() alone, steps/s with the resets) of a gym-faced gfootball env.

    A round ends on the env's done or after ROUND_STEPS. Step-alone time leaves out the steps that end a
    round, as in steps_match, where such a step also starts the next round.
    """
    rng = np.random.default_rng(seed)
    shooter = np.asarray(SHOOTER_ACTIONS)[rng.integers(len(SHOOTER_ACTIONS), size=steps)]
    keeper = np.asarray(GOALKEEPER_ACTIONS)[rng.integers(len(GOALKEEPER_ACTIONS), size=steps)]
    env.reset()
    t_round = 0
    stepping, stepped = 0.0, 0
    start = time.perf_counter()
    for a, b in zip(shooter.tolist(), keeper.tolist()):
        before = time.perf_counter()
        _, _, done, _ = env.step([a, b])
        t_round += 1
        if done or t_round >= ROUND_STEPS:
            env.reset()
            t_round = 0
        else:
            stepping += time.perf_counter() - before
            stepped += 1
    return stepped / stepping, steps / (time.perf_counter() - start)


def steps_match(match: FootballMatch, steps: int, seed: int) -> tuple[float, float]:
    """(steps/s of step() alone, steps/s with the round and episode resets) of FootballMatch."""
    rng = np.random.default_rng(seed)
    shooter = rng.integers(len(SHOOTER_ACTIONS), size=steps).tolist()
    keeper = rng.integers(len(GOALKEEPER_ACTIONS), size=steps).tolist()
    match.reset(seed=seed)
    stepping, stepped = 0.0, 0
    start = time.perf_counter()
    for a, b in zip(shooter, keeper):
        before = time.perf_counter()
        outcome, truncated = match.step(a, b)[3:]
        if outcome is None and not truncated:
            stepping += time.perf_counter() - before
            stepped += 1
        if truncated:
            match.reset()
    return stepped / stepping, steps / (time.perf_counter() - start)


def reset_gym(env, resets: int) -> float:
    """Seconds per round reset by the gym env's reset() (gfootball keeps the engine)."""
    env.reset()
    total = 0.0
    for _ in range(resets):
        env.step([0, 0])
        start = time.perf_counter()
        env.reset()
        total += time.perf_counter() - start
    return total / resets


def reset_match(match: FootballMatch, resets: int) -> float:
    """Seconds per round reset of FootballMatch (the engine's reset on the same engine)."""
    match.reset(seed=0)
    total = 0.0
    for _ in range(resets):
        match.step(0, 0)
        start = time.perf_counter()
        match.reset()
        total += time.perf_counter() - start
    return total / resets


def reset_snapshot(match: FootballMatch, resets: int) -> tuple[float, int]:
    """Seconds per round reset by restoring an engine snapshot of the round start, and its size in bytes."""
    env = match._env
    match.reset(seed=0)
    snapshot = env.get_state()
    total = 0.0
    for _ in range(resets):
        env.step([0, 0])
        start = time.perf_counter()
        env.set_state(snapshot)
        total += time.perf_counter() - start
    return total / resets, len(snapshot)


def rebuild(rebuilds: int) -> float:
    """Seconds to build a new engine per round, the alternative to reusing one.

    The built envs stay open: gfootball hands a closed env's engine to the next one it builds, which
    would measure reuse again.
    """
    alive = []
    total = 0.0
    for i in range(rebuilds):
        start = time.perf_counter()
        match = FootballMatch(seed=i)
        match.reset()
        total += time.perf_counter() - start
        alive.append(match)
    return total / rebuilds


def run(args) -> list[dict]:
    rows = []

    def add(what, option, value, unit, default, chosen, note=""):
        ratio = value / default
        rows.append({"what": what, "option": option, "value": value, "unit": unit,
                     "ratio_vs_default": ratio, "chosen": chosen, "note": note})
        mark = "  (chosen)" if chosen else ""
        print(f"{what:<14} {option:<56} {value:>10.4g} {unit:<8} {ratio:>7.2f}x{mark}")

    first_start = time.perf_counter()
    default_env = gym_env("extracted")
    first_build = time.perf_counter() - first_start
    measured = [("default: create_environment, 'extracted' (SMM)",
                 steps_gym(default_env, args.steps, args.seed), False, "")]
    for rep in ("simple115v2", "raw"):
        env = gym_env(rep)
        measured.append((f"create_environment, representation '{rep}'", steps_gym(env, args.steps, args.seed),
                         False, ""))
        env.close()
    wrapped = FootballMatch(seed=args.seed, wrapper=True)
    measured.append(("FootballMatch through gfootball's FootballEnv, raw, 14-vectors",
                     steps_match(wrapped, args.steps, args.seed), False,
                     "its rounds also end when the goalkeeper holds the ball first: more resets per step"))
    wrapped.close()
    match = FootballMatch(seed=args.seed)
    measured.append(("FootballMatch: the engine core, 14-vectors mirrored by us",
                     steps_match(match, args.steps, args.seed), True,
                     "no per-agent deep copies of the observation; same observations (test_football)"))
    fast = FootballMatch(FootballConfig(physics_steps_per_frame=5), seed=args.seed)
    measured.append(("FootballMatch, physics_steps_per_frame 5 (not 10)",
                     steps_match(fast, args.steps, args.seed), False,
                     "half the game time per step: changes the game, not used"))
    fast.close()
    for i, what in enumerate(("steps/s", "steps/s+resets")):
        default = measured[0][1][i]
        for option, values, chosen, note in measured:
            add(what, option, values[i], "steps/s", default, chosen, note)

    default_reset = reset_gym(default_env, args.resets)
    add("reset_ms", "default: create_environment reset()", 1e3 * default_reset, "ms", 1e3 * default_reset,
        False)
    add("reset_ms", "FootballMatch: engine reset, same engine", 1e3 * reset_match(match, args.resets), "ms",
        1e3 * default_reset, True)
    snap, size = reset_snapshot(match, args.resets)
    add("reset_ms", "restore an engine snapshot (set_state)", 1e3 * snap, "ms", 1e3 * default_reset, False,
        f"snapshot {size} bytes; replays the engine's random state every round, not used")
    add("reset_ms", "rebuild: a new engine per round (FootballMatch())", 1e3 * rebuild(args.rebuilds), "ms",
        1e3 * default_reset, False)
    add("build_s", "first env in the process (engine + assets)", first_build, "s", first_build, False)
    match.close()
    default_env.close()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1500, help="timed steps per configuration")
    parser.add_argument("--resets", type=int, default=60, help="timed round resets per configuration")
    parser.add_argument("--rebuilds", type=int, default=3, help="engines built for the rebuild row")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", help="optional CSV file for the figures (its config goes next to it, .json)")
    args = parser.parse_args()
    if args.steps < 1 or args.resets < 1 or args.rebuilds < 1:
        parser.error("--steps, --resets and --rebuilds must be >= 1")
    try:
        football._require_gfootball()
    except FootballNotInstalledError as exc:
        print(f"football_steps.py: {exc}", file=sys.stderr)
        sys.exit(2)
    rows = run(args)
    if args.out:
        out = Path(args.out)
        with open(out, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]) + ["machine"])
            writer.writeheader()
            for row in rows:
                writer.writerow({**row, "value": f"{row['value']:.4g}", "machine": platform.node(),
                                 "ratio_vs_default": f"{row['ratio_vs_default']:.3f}"})
        config = {**vars(args), "python": sys.version.split()[0]}
        out.with_suffix(".json").write_text(json.dumps(config, indent=2))


if __name__ == "__main__":
    main()
