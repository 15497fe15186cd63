"""What the football simulation and graph tests share: a tiny shooter pool and a football ego checkpoint.

Not a test module. The shipped pool (mpr_ros/data/football_pool) is made by a long training run, so the
tests train their own pairs for one collection each (a few seconds per shooter), and the ego is a freshly
initialised PPO (fixed torch seed) saved in the football study's checkpoint format.
"""
import os
from pathlib import Path
import shutil

import numpy as np
import pytest
import torch

from mpr_ros import football_pool
from mpr_ros.checkpoint import save_checkpoint
from mpr_ros.envs import football
from mpr_ros.learners.ppo import PPO
from mpr_ros.methods import get_method

REQUIRED = os.environ.get("MPR_FOOTBALL_REQUIRED", "") not in ("", "0")
try:
    import gfootball.env  # noqa: F401
    HAVE_GFOOTBALL = True
except ImportError:
    HAVE_GFOOTBALL = False
needs_gfootball = pytest.mark.skipif(
    not HAVE_GFOOTBALL and not REQUIRED,
    reason=f"football extra not installed ({football.INSTALL_COMMAND}); MPR_FOOTBALL_REQUIRED=1 makes this a "
           f"failure")
HIDE_GFOOTBALL = ("import sys\n"
                  "for name in ('gfootball', 'gfootball.env', 'gfootball_engine'):\n"
                  "    sys.modules[name] = None  # import of a None entry raises ImportError\n")
TINY_POOL = football_pool.PoolConfig(iterations=1, episodes_per_collection=2)


def make_pool(out: Path, ids) -> Path:
    """A pool folder with the shooters ``ids``, each trained for one collection of two episodes."""
    for i in ids:
        football_pool.train_pair(i, TINY_POOL, out)
    return out


def damaged_pool(pool: Path, out: Path) -> Path:
    """A copy of ``pool`` whose shooter_3 is cut short and whose shooter_4 is a goalkeeper's file."""
    shutil.copytree(pool, out)
    path = football_pool.shooter_path(out, 3)
    path.write_bytes(path.read_bytes()[:3000])
    shutil.copy(football_pool.goalkeeper_path(out, 4), football_pool.shooter_path(out, 4))
    return out


def make_ego_checkpoint(path: Path, pool: Path, method: str = "ppo+mpr-nors", seed: int = 0) -> Path:
    """A football goalkeeper checkpoint in the study's format from a freshly initialised PPO."""
    torch.manual_seed(seed)
    config = football_pool.football_ppo_config()
    learner = PPO(football.OBS_DIM, len(football.GOALKEEPER_ACTIONS), len(football.SHOOTER_ACTIONS), None,
                  get_method(method), config)
    rng = np.random.default_rng(seed)
    d2 = [[0.0, 0.0, 0.6, 0.8], [0.0, 0.0, 0.6, 0.8], [0.6, 0.6, 0.0, 0.4], [0.8, 0.8, 0.4, 0.0]]
    refs = None if learner.phi is None else rng.normal(0.0, 0.3, (4, config.phi.embedding_dim)).tolist()
    save_checkpoint(path, learner.state_dict(), {
        "env": "football", "method": method, "seed": seed, "ppo": config.to_dict(),
        "obs_labels": list(football.OBS_LABELS), "action_labels": list(football.GOALKEEPER_ACTION_LABELS),
        "action_bound": None, "opponents": [f"pi_{i}" for i in football_pool.TRAIN_SHOOTERS], "d2": d2,
        "reference_representations": refs, "pool": str(pool)})
    return path
