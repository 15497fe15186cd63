"""The descriptions of Push, Keep and 1v1 Football, registered on import (mpr_ros.envs loads this module on
its first lookup): their labels, spaces, opponents and parsers, d2 estimators, learners and study defaults.

Football's description needs no gfootball (only a football Simulation imports it).
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from mpr_ros.distance import kl_d2_matrix, sw_d2_matrix
from mpr_ros.envs import Box, Discrete, EnvDescription, register
from mpr_ros.envs import football, football_shooters, keep, push
from mpr_ros.learners.ppo import PPOConfig

SHIPPED_PUSH_CHECKPOINT = Path(__file__).resolve().parents[1] / "data" / "push_mpr_nors.safetensors"
"""The small Push checkpoint the package ships (mpr_ros/data/README.md says how it was made)."""
SHIPPED_KEEP_CHECKPOINT = Path(__file__).resolve().parents[1] / "data" / "keep_ppo_mpr_nors.safetensors"
"""Keep's: run ppo+mpr-nors/seed_0 of the Keep study (mpr_ros/data/README.md)."""
SHIPPED_FOOTBALL_CHECKPOINT = (Path(__file__).resolve().parents[1] / "data"
                               / "football_ppo_mpr_nors.safetensors")
"""Football's goalkeeper: PPO+MPR-NoRS seed 0 at Keep's update schedule (mpr_ros/data/README.md)."""


# --- opponents ---------------------------------------------------------------------------------

def parse_push_opponents(opponents: str | Sequence) -> tuple:
    """Push: 'train', 'test', '0.5' or '0.1,0.3' (or a sequence of d) -> thresholds d."""
    if isinstance(opponents, str):
        text = opponents.strip()
        if text == "train":
            return push.TRAIN_THRESHOLDS
        if text == "test":
            return (push.TEST_THRESHOLD,)
        try:
            values = tuple(float(x) for x in text.split(","))
        except ValueError:
            raise ValueError(f"opponents must be 'train', 'test' or a comma list of d, got "
                             f"{opponents!r}") from None
    else:
        values = tuple(float(x) for x in opponents)
    if not values:
        raise ValueError("opponents must name at least one opponent")
    for d in values:
        push.Defender(d)  # validates: finite, >= 0
    return values


def parse_keep_opponents(opponents: str | Sequence) -> tuple:
    """Keep: 'train', 'test' (-> (), random per episode), 'unseen', '(45,1,0.5),(0,1,0.3)' or a sequence of
    triples -> (angle, distance, force) triples."""
    if isinstance(opponents, str):
        text = opponents.strip()
        named = {"train": keep.TRAIN_OPPONENTS, "test": (), "unseen": keep.UNSEEN_OPPONENTS}
        return named[text] if text in named else keep.parse_opponent_spec(text)
    triples = tuple(keep.Puller.of(t).triple for t in opponents)
    if not triples:
        raise ValueError("opponents must name at least one opponent")
    return triples


def _shooter_id(x) -> int | None:
    """'3', 'pi_3' or 3 -> 3; None for anything else (negative, a float, a bool)."""
    if isinstance(x, str):
        x = x.strip()
        x = x[3:] if x.startswith("pi_") else x
        return int(x) if x.isdigit() else None
    if isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_)) and x >= 0:
        return int(x)
    return None


def parse_football_opponents(opponents: str | Sequence) -> tuple[int, ...]:
    """Football: 'train' (0, 0, 1, 2), 'test' (3..9), '5', '3,4' or 'pi_3,pi_4' (or a sequence of ids)
    -> shooter ids."""
    train, test = football_shooters.TRAIN_SHOOTERS, football_shooters.TEST_SHOOTERS
    expected = (f"'train' ({','.join(map(str, train))}), 'test' "
                f"({','.join(map(str, test))}) or a comma list of shooter ids in "
                f"0..{football_shooters.POOL_SIZE - 1} such as '3,4' (labels pi_<id>)")
    if isinstance(opponents, str):
        text = opponents.strip()
        if text in ("train", "test"):
            return train if text == "train" else test
        items = text.split(",")
    else:
        items = list(opponents)
    ids = tuple(_shooter_id(x) for x in items)
    if not ids or None in ids:
        raise ValueError(f"football opponents must be {expected}, got {opponents!r}")
    unknown = [i for i in ids if i >= football_shooters.POOL_SIZE]
    if unknown:
        raise ValueError(f"unknown shooter id {unknown[0]} in opponents {opponents!r}: the pool has shooters "
                         f"0..{football_shooters.POOL_SIZE - 1}; expected {expected}")
    return ids


# --- the study: opponents on the command line and in a config -----------------------------------

def _csv_floats(text: str, what: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"expected a comma-separated list of {what}, got {text!r}") from None


def push_study_opponents(train: str | None, test: str | None) -> dict:
    settings = {}
    if train is not None:
        settings["train_opponents"] = _csv_floats(train, "defender thresholds d")
    if test is not None:
        try:
            settings["test_opponent"] = float(test)
        except ValueError:
            raise ValueError(f"--test-opponent: expected a defender threshold d, got {test!r}") from None
    return settings


def keep_study_opponents(train: str | None, test: str | None) -> dict:
    settings = {}
    if train is not None:
        settings["train_opponents"] = keep.parse_opponent_spec(train)
    if test is not None:
        if test.strip() == "random":
            settings["test_opponent"] = None
        else:
            triples = keep.parse_opponent_spec(test)
            if len(triples) != 1:
                raise ValueError(f"--test-opponent takes 'random' or one triple, got {len(triples)}")
            settings["test_opponent"] = triples[0]
    return settings


def football_study_opponents(train: str | None, test: str | None) -> dict:
    settings = {}
    if train is not None:
        settings["train_opponents"] = football_shooters.parse_shooter_ids(train, "--train-opponents")
    if test is not None:
        if test.strip() == "test":
            settings["test_opponent"] = None
        else:
            ids = football_shooters.parse_shooter_ids(test, "--test-opponent")
            if len(ids) != 1:
                raise ValueError(f"--test-opponent takes 'test' or one shooter id, got {test!r}")
            settings["test_opponent"] = ids[0]
    return settings


def _push_only_settings(cfg) -> None:
    if cfg.defender_start != push.PushConfig.defender_start:
        raise ValueError(f"defender_start is a Push setting (env {cfg.env!r})")


def validate_push_study(cfg) -> None:
    for d in (*cfg.train_opponents, cfg.test_opponent):
        push.Defender(d)
    push.PushConfig(defender_start=cfg.defender_start)


def validate_keep_study(cfg) -> None:
    _push_only_settings(cfg)
    for t in (*cfg.train_opponents, *cfg.unseen_opponents):
        keep.Puller.of(t)
    if cfg.test_opponent is not None:
        keep.Puller.of(cfg.test_opponent)


def validate_football_study(cfg) -> None:
    _push_only_settings(cfg)
    ids = (*cfg.train_opponents, *cfg.unseen_opponents,
           *(() if cfg.test_opponent is None else (cfg.test_opponent,)))
    football_shooters.parse_shooter_ids(",".join(map(str, ids)), "football shooters")
    if cfg.test_opponent is None and not cfg.unseen_opponents:
        raise ValueError("football: no test shooters (unseen_opponents) and no test_opponent")


def _keep_label(o) -> str:
    return "({:g},{:g},{:g})".format(*o)


def _push_test_label(cfg) -> str:
    return f"test opponent d={cfg.test_opponent:g}"


def _keep_test_label(cfg) -> str:
    if cfg.test_opponent is None:
        return "a new random test opponent per episode"
    return "test opponent " + _keep_label(cfg.test_opponent)


def _football_test_label(cfg) -> str:
    if cfg.test_opponent is not None:
        return f"test shooter pi_{cfg.test_opponent}"
    return "test shooters " + ", ".join(f"pi_{i}" for i in cfg.unseen_opponents)


# --- the study's defaults (Push's are StudyConfig's own) ------------------------------------------

def football_ppo_config(**settings) -> PPOConfig:
    """Appendix D's PPO: 10 updates with batch 64 and 6 encoder updates with batch 10 per 16 episodes."""
    base = dict(update_iterations=10, minibatch_size=64, encoder_updates=6, encoder_batch_size=10,
                buffer_episodes=320, entropy_coef=0.01)
    return PPOConfig(**{**base, **settings})


KEEP_DEFAULTS: dict = dict(
    methods=("ppo", "ppo+mpr-nors", "ppo+mpr-rs", "ppo+actpred", "ppo+triplet"),
    train_opponents=keep.TRAIN_OPPONENTS, test_opponent=None, unseen_opponents=keep.UNSEEN_OPPONENTS,
    total_steps=320_000, num_envs=64, test_every=6400, test_episodes=100, moving_average=5,
    num_sample=200, resample_every=64_000, mds_episodes=20)
FOOTBALL_DEFAULTS: dict = dict(
    methods=("ppo", "ppo+mpr-nors", "ppo+mpr-rs", "ppo+actpred", "ppo+triplet"),
    train_opponents=football_shooters.TRAIN_SHOOTERS, test_opponent=None,
    unseen_opponents=football_shooters.TEST_SHOOTERS, total_steps=76_800, num_envs=16, test_every=4800,
    test_episodes=7, moving_average=5, num_sample=10, resample_every=25_600, mds_episodes=5,
    ppo=football_ppo_config())
PUSH_PRESETS: dict[str, dict] = {
    # The quick look: MPR against plain DQN, one seed, a shorter budget.
    "demo": dict(methods=("dqn", "dqn+mpr-nors"), seeds=(0,), total_steps=20_000),
    # The paper's Push study at the default budget.
    "paper": dict(),
}
KEEP_PRESETS: dict[str, dict] = {
    "demo": dict(methods=("ppo", "ppo+mpr-nors"), seeds=(0,), total_steps=192_000),
    "paper": dict(),
}
FOOTBALL_PRESETS: dict[str, dict] = {
    "demo": dict(methods=("ppo", "ppo+mpr-nors"), seeds=(0,), total_steps=19_200),
    "paper": dict(),
}


PUSH = register(EnvDescription(
    name="push", obs_labels=push.EGO_OBS_LABELS,
    action_space=Discrete(push.NUM_ACTIONS), opponent_action_space=Discrete(push.NUM_ACTIONS),
    episode_length=push.PushConfig().episode_length,
    train_opponents=push.TRAIN_THRESHOLDS, test_opponents=(push.TEST_THRESHOLD,),
    parse_opponents=parse_push_opponents, d2=kl_d2_matrix, learner="dqn",
    simulator="mpr_ros.simulation:PushSimulator",
    train_run="mpr_ros.studies.push:train_run", study_defaults={}, study_presets=PUSH_PRESETS,
    validate_study=validate_push_study, study_opponents_from_args=push_study_opponents,
    opponent_label=lambda d: f"d={d:g}", test_label=_push_test_label, plots=("heatmaps", "mds"),
    shipped_checkpoint=SHIPPED_PUSH_CHECKPOINT))

KEEP = register(EnvDescription(
    name="keep", obs_labels=keep.EGO_OBS_LABELS,
    action_space=Box(keep.ACTION_LABELS, -keep.KeepConfig().max_force, keep.KeepConfig().max_force),
    opponent_action_space=Box(keep.ACTION_LABELS, -keep.MAX_OPPONENT_FORCE, keep.MAX_OPPONENT_FORCE),
    episode_length=keep.KeepConfig().episode_length,
    train_opponents=keep.TRAIN_OPPONENTS, test_opponents=(),
    parse_opponents=parse_keep_opponents, d2=sw_d2_matrix, learner="ppo",
    simulator="mpr_ros.simulation:KeepSimulator",
    train_run="mpr_ros.studies.keep:train_run", study_defaults=KEEP_DEFAULTS, study_presets=KEEP_PRESETS,
    validate_study=validate_keep_study, study_opponents_from_args=keep_study_opponents,
    opponent_label=_keep_label, test_label=_keep_test_label, plots=("mds_keep",),
    shipped_checkpoint=SHIPPED_KEEP_CHECKPOINT))

FOOTBALL = register(EnvDescription(
    name="football", obs_labels=football.OBS_LABELS,
    action_space=Discrete(len(football.GOALKEEPER_ACTIONS), football.GOALKEEPER_ACTION_LABELS),
    opponent_action_space=Discrete(len(football.SHOOTER_ACTIONS)),
    episode_length=football.FootballConfig().episode_steps,
    train_opponents=football_shooters.TRAIN_SHOOTERS, test_opponents=football_shooters.TEST_SHOOTERS,
    parse_opponents=parse_football_opponents, d2=kl_d2_matrix, learner="ppo",
    simulator="mpr_ros.simulation:FootballSimulator",
    train_run="mpr_ros.studies.football:train_run", study_defaults=FOOTBALL_DEFAULTS,
    study_presets=FOOTBALL_PRESETS, validate_study=validate_football_study,
    study_opponents_from_args=football_study_opponents, opponent_label=lambda o: f"pi_{int(o)}",
    test_label=_football_test_label, plots=("heatmaps", "mds_keep"),
    takes_pool=True, torch_threads=1, ego_role="goalkeeper",
    require_installed=football._require_gfootball, shipped_checkpoint=SHIPPED_FOOTBALL_CHECKPOINT))
