"""Ablation of the Football study: Keep's PPO update schedule instead of Appendix D's.

Appendix D makes 10 PPO updates of batch 64 (and 6 encoder updates of batch 10) per collection of 16
episodes; at the study's budget the goalkeeper's policy then stays close to uniform (docs/results.md,
"Football"). This runs the given methods with 80 updates of batch 1024 and 15 encoder updates of batch 20
(Keep's, Appendix C), everything else as the football preset:

    python tools/football_more_updates.py      # PPO and PPO+MPR-NoRS, seed 0: results/football_more_updates/
    python tools/football_more_updates.py --methods ppo,ppo+oracle --seeds 0,1,2 \\
        --out results/football_oracle_more_updates   # the oracle bound at this schedule
"""
import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mpr_ros.envs.builtin import football_ppo_config  # noqa: E402
from mpr_ros.studies.config import StudyConfig  # noqa: E402
from mpr_ros.studies.football import train_run  # noqa: E402
from mpr_ros.studies.run import run_study  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", default="ppo,ppo+mpr-nors", help="comma-separated methods")
    parser.add_argument("--seeds", default="0", help="comma-separated seeds")
    parser.add_argument("--out", type=Path, default=Path("results/football_more_updates"),
                        help="results folder")
    parser.add_argument("--workers", type=int, default=1, help="runs in parallel (no effect on results)")
    args = parser.parse_args(argv)
    ppo = football_ppo_config(update_iterations=80, minibatch_size=1024, encoder_updates=15,
                              encoder_batch_size=20)
    cfg = StudyConfig.for_env("football", methods=tuple(args.methods.split(",")),
                              seeds=tuple(int(s) for s in args.seeds.split(",")), ppo=ppo)
    run_study(cfg, args.out, train_run, workers=args.workers, quiet=True)


if __name__ == "__main__":
    main()
