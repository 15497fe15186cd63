"""The study: Algorithm 1 (joint training of MPR and RL) and the paper's test protocol.

    python -m mpr_ros.study --preset paper --out results/push
    python -m mpr_ros.study --methods dqn,dqn+mpr-nors --seeds 0,1 --total-steps 20000 --out /tmp/r
    python -m mpr_ros.study --env keep --preset paper --out results/keep
    python -m mpr_ros.study --env football --preset paper --out results/football   # the football extra
    python -m mpr_ros.study --seeds 5,6,7,8,9 --ray auto --out results/push   # 5 more seeds, on a Ray cluster
    python -m mpr_ros.study --config my_study.toml --dqn.learning-rate 5e-4 --out /tmp/r

Every setting of config.json can be given: from a file (--config: TOML or YAML, config.json's keys, a `dqn`
and a `ppo` table of their own), and as a flag (--test-episodes 20, --dqn.batch-size 32, --ppo.hidden-sizes
64,64,64); a flag beats the file, the file beats the preset. `--config results/push/config.json` is that
study again.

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
import functools
import importlib.util
import sys
from pathlib import Path

from mpr_ros.envs import env_names, env_spec, push
from mpr_ros.learners.dqn import Z_INPUTS
from mpr_ros.methods import METHODS
from mpr_ros.studies.config import (SECTIONS, StudyConfig, apply_settings, load_settings, preset_names,
                                    settings_of)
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


# Settings with a flag of their own above; every other key of config.json gets one generated from its field.
_OWN_FLAGS = {"": {"env", "methods", "seeds", "train_opponents", "test_opponent", "total_steps", "num_envs",
                   "test_every", "normalize_d2", "defender_start", "pool"},
              "dqn": {"z_input"}, "ppo": set()}


def _generated_flags():
    """(section, key, flag, setting) of every setting without a flag of its own."""
    for section in ("", *SECTIONS):
        for key, setting in settings_of(section).items():
            if key not in _OWN_FLAGS[section]:
                flag = "--" + (f"{section}." if section else "") + key.replace("_", "-")
                yield section, key, flag, setting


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
    p.add_argument("--tensorboard", type=Path, metavar="DIR",
                   help="also write each run's metrics as TensorBoard curves under DIR/<method>/seed_<k> "
                        "while it runs (the tensorboard extra; metrics.csv stays the record)")
    p.add_argument("--config", type=Path, metavar="FILE",
                   help="settings file (.toml, .yaml or .json with config.json's keys, e.g. a study's "
                        "config.json); over the preset, under the flags")
    group = p.add_argument_group("every other setting of config.json (the env's default unless given)")
    for section, key, flag, setting in _generated_flags():
        group.add_argument(flag, dest=f"setting:{section}:{key}", metavar=setting.metavar,
                           help=setting.doc.split(". ")[0].rstrip("."))
    return p


def _flag_settings(args: argparse.Namespace) -> dict:
    """The generated flags given, in config.json's shape."""
    out: dict = {}
    for dest, value in vars(args).items():
        if dest.startswith("setting:") and value is not None:
            _, section, key = dest.split(":")
            (out.setdefault(section, {}) if section else out)[key] = value
    return out


def config_from_args(args: argparse.Namespace) -> StudyConfig:
    """The preset, then the --config file, then the flags."""
    from_file = load_settings(args.config) if args.config is not None else {}
    env = args.env or from_file.get("env") or "push"
    description = env_spec(env)
    if args.preset not in description.study_presets:
        raise ValueError(f"env {env!r} has no preset {args.preset!r}; expected one of "
                         f"{', '.join(description.study_presets)}")
    cfg = StudyConfig.for_env(env, **description.study_presets[args.preset])
    cfg = apply_settings(cfg, {k: v for k, v in from_file.items() if k != "env"})
    flags = {key: getattr(args, key) for key in ("methods", "seeds", "total_steps", "num_envs", "test_every",
                                                 "normalize_d2", "defender_start")
             if getattr(args, key) is not None}
    flags.update(description.study_opponents_from_args(args.train_opponents, args.test_opponent))
    if args.pool is not None:
        if not description.takes_pool:
            raise ValueError("--pool is for --env football")
        flags["pool"] = str(Path(args.pool).absolute())
    generated = _flag_settings(args)
    if args.z_input is not None:
        generated.setdefault("dqn", {})["z_input"] = args.z_input
    for section in SECTIONS:
        if section in generated and section != description.learner:
            name = "--z-input" if section == "dqn" and args.z_input is not None else f"--{section}.*"
            raise ValueError(f"{name} is for the {section.upper()} envs; {env} trains {description.learner}, "
                             f"whose settings are --{description.learner}.*")
    cfg = apply_settings(apply_settings(cfg, flags), generated, text=True)
    cfg.validate()
    return cfg


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    try:
        cfg = config_from_args(args)
        train = env_spec(cfg.env).resolve_train_run()
        if args.tensorboard is not None:
            if importlib.util.find_spec("tensorboard") is None:
                raise RuntimeError("--tensorboard needs the tensorboard extra: pip install -r requirements-"
                                   "tensorboard.txt, or MPR_EXTRAS=tensorboard source scripts/venv.sh")
            train = functools.partial(train, tensorboard=args.tensorboard.absolute())
        results = run_study(cfg, args.out, train, args.workers, args.quiet, ray=args.ray)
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
