"""The study: Algorithm 1 (joint training of MPR and RL) and the paper's test protocol.

    python -m mpr_ros.study --preset paper --out results/push
    python -m mpr_ros.study --methods dqn,dqn+mpr-nors --seeds 0,1 --total-steps 20000 --out /tmp/r
    python -m mpr_ros.study --env keep --preset paper --out results/keep
    python -m mpr_ros.study --env football --preset paper --out results/football   # the football extra
    python -m mpr_ros.study --seeds 5,6,7,8,9 --ray auto --out results/push   # 5 more seeds, on a Ray cluster

The command line of mpr_ros.studies: three envs, Push (discrete actions, DQN, symmetric-KL d2), Keep
(continuous actions, PPO, sliced-Wasserstein d2) and 1v1 Football (discrete actions, PPO, symmetric-KL d2
against the shooter pool), each a module of mpr_ros.studies on the one run loop of mpr_ros.studies.run. The
env's description names its module's one-run function; this module, above them all, resolves it.

The results folder (mpr_ros.studies.folders): a folder holding a different study is refused, never
overwritten, and a folder holding the same study resumes where it stopped, taking the methods and seeds
asked of it now besides those asked before; invocations running at once on one folder share its runs out.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from mpr_ros.envs import env_names, env_spec, push
from mpr_ros.learners.dqn import Z_INPUTS
from mpr_ros.methods import METHODS
from mpr_ros.studies.config import StudyConfig, preset_names
from mpr_ros.studies.run import parse_ray_address, run_study


# --- command line ---------------------------------------------------------------------------

def _csv_of(kind, what, error=argparse.ArgumentTypeError):
    def parse(text: str):
        try:
            return tuple(kind(x) for x in text.split(",") if x.strip())
        except ValueError:
            raise error(f"expected a comma-separated list of {what}, got {text!r}") from None
    return parse


def _ray_address(text: str) -> str:
    try:
        return parse_ray_address(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mpr_ros.study", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=preset_names(), default="paper",
                   help="starting point for every setting below (default: paper)")
    p.add_argument("--out", type=Path, required=True, help="results folder")
    p.add_argument("--env", help=f"environment ({', '.join(env_names())})")
    p.add_argument("--methods", type=_csv_of(str, "method names"),
                   help=f"comma-separated methods: {', '.join(METHODS)}")
    p.add_argument("--seeds", type=_csv_of(int, "integer seeds"), help="comma-separated seeds, e.g. 0,1,2")
    p.add_argument("--train-opponents",
                   help="training opponents: Push, comma-separated defender thresholds d (0.1,0.3); Keep, "
                        "puller triples '(angle,distance,force),...' or 'angle,distance,force;...'; "
                        "Football, shooter ids (0,0,1,2)")
    p.add_argument("--test-opponent",
                   help="test opponent: Push, a defender threshold d; Keep, 'random' (a new one per "
                        "episode, the paper's ranges) or one triple; Football, 'test' (pi_3..pi_9 in turn) "
                        "or one shooter id")
    p.add_argument("--pool", help="Football: the shooter pool folder (default: the shipped pool)")
    p.add_argument("--total-steps", type=int, help="env steps of training per run")
    p.add_argument("--num-envs", type=int, help="episodes collected per iteration")
    p.add_argument("--test-every", type=int, help="env steps between tests")
    p.add_argument("--normalize-d2", action="store_true", default=None,
                   help="scale d2 so that its largest entry is 1 (not in the paper)")
    p.add_argument("--defender-start", choices=push.DEFENDER_STARTS,
                   help="Push: where the defender starts (default target; uniform is MPE's spawn)")
    p.add_argument("--z-input", choices=Z_INPUTS,
                   help="DQN envs (Push): how phi's representation joins the Q-network (default raw, the "
                        "paper's; layernorm: normalised without learned affine, not in the paper)")
    p.add_argument("--workers", type=int, default=2,
                   help="runs in parallel (default 2; no effect on results)")
    p.add_argument("--ray", metavar="ADDRESS", type=_ray_address,
                   help="run on a Ray cluster instead (the ray extra): auto, HOST:PORT, ray://HOST:PORT, or "
                        "local:N for one of N CPUs on this machine; one CPU per run, --workers unused. "
                        "Every node must see --out at the same path")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def config_from_args(args: argparse.Namespace) -> StudyConfig:
    env = args.env or "push"
    description = env_spec(env)
    if args.preset not in description.study_presets:
        raise ValueError(f"env {env!r} has no preset {args.preset!r}; expected one of "
                         f"{', '.join(description.study_presets)}")
    settings = dict(description.study_presets[args.preset])
    for key in ("methods", "seeds", "total_steps", "num_envs", "test_every", "normalize_d2",
                "defender_start"):
        value = getattr(args, key)
        if value is not None:
            settings[key] = value
    settings.update(description.study_opponents_from_args(args.train_opponents, args.test_opponent))
    if args.z_input is not None:
        if description.learner != "dqn":
            raise ValueError(f"--z-input is for the DQN envs (push); {env} trains {description.learner}, "
                             f"whose networks take z as phi gives it")
        dqn = settings.get("dqn", StudyConfig.for_env(env).dqn)
        settings["dqn"] = dataclasses.replace(dqn, z_input=args.z_input)
    if args.pool is not None:
        if not description.takes_pool:
            raise ValueError("--pool is for --env football")
        settings["pool"] = str(Path(args.pool).absolute())
    cfg = StudyConfig.for_env(env, **settings)
    cfg.validate()
    return cfg


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    try:
        cfg = config_from_args(args)
        results = run_study(cfg, args.out, env_spec(cfg.env).resolve_train_run(), args.workers, args.quiet,
                            ray=args.ray)
    except ValueError as e:
        parser.error(str(e))
    except RuntimeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    for r in results:
        print(f"{r['method']:>14}: final test return {r['final_test_return_mean']:.2f} "
              f"+- {r['final_test_return_std']:.2f} over {r['seeds']} seed(s)")
    print(f"results in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
