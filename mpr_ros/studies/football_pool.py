"""The shooter pool's command: pre-train the pool (mpr_ros.studies.football_pool_train) or report how
diverse it is (mpr_ros.studies.football_report).

    python -m mpr_ros.studies.football_pool train --out mpr_ros/data/football_pool     # the shipped pool
    python -m mpr_ros.studies.football_pool report --pool mpr_ros/data/football_pool \
        --out results/football_pool
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mpr_ros.envs import football
from mpr_ros.envs.football_shooters import POOL_SIZE, SHIPPED_POOL, parse_shooter_ids
from mpr_ros.studies import football_report
from mpr_ros.studies.football_pool_train import PoolConfig, train_pool


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(prog="python -m mpr_ros.studies.football_pool",
                                description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="pre-train shooter/goalkeeper pairs (resumes)")
    t.add_argument("--out", type=Path, default=SHIPPED_POOL)
    t.add_argument("--pairs", default=",".join(map(str, range(POOL_SIZE))), help="pair ids (default 0..9)")
    t.add_argument("--iterations", type=int, default=PoolConfig.iterations)
    t.add_argument("--workers", type=int, default=2)
    t.add_argument("--learning-rate", type=float, default=PoolConfig.learning_rate,
                   help="shooter's Adam step")
    t.add_argument("--entropy-coef", type=float, default=PoolConfig.entropy_coef,
                   help="shooter's entropy bonus")
    t.add_argument("--epochs", type=int, default=PoolConfig.epochs, help="shooter's passes per collection")
    r = sub.add_parser("report", help="diversity table and joint-action heatmaps of a pool")
    r.add_argument("--pool", type=Path, default=SHIPPED_POOL)
    r.add_argument("--out", type=Path, required=True)
    r.add_argument("--episodes", type=int, default=10, help="episodes per shooter and goalkeeper")
    r.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.command == "train":
        football._require_gfootball()
        if args.iterations < 1 or args.epochs < 1 or args.learning_rate <= 0 or args.entropy_coef < 0:
            p.error("--iterations >= 1, --epochs >= 1, --learning-rate > 0 and --entropy-coef >= 0 are "
                    "required")
        cfg = PoolConfig(iterations=args.iterations, learning_rate=args.learning_rate,
                         entropy_coef=args.entropy_coef, epochs=args.epochs)
        train_pool(args.out, cfg, parse_shooter_ids(args.pairs, "--pairs"), args.workers, argv)
        return 0
    football_report.report(args.pool, args.out, args.episodes, args.seed)
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except football.FootballNotInstalledError as e:
        raise SystemExit(str(e)) from None
