"""mpr_ros.envs: one description per env (EnvDescription), Push, Keep and Football registered, a user's env
registered from its own module (test/envs_user.py) and found like the three, unknown names refused."""
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mpr_ros.checkpoint import load_checkpoint
from mpr_ros.distance import kl_d2_matrix, sw_d2_matrix
from mpr_ros.envs import Box, Discrete, EnvDescription, env_names, env_spec, register
from mpr_ros.envs import football, keep, push
from mpr_ros.policy import default_checkpoint

REPO = Path(__file__).resolve().parents[1]


def test_builtin_descriptions():
    assert env_names()[:3] == ("push", "keep", "football")
    p, k, f = env_spec("push"), env_spec("keep"), env_spec("football")
    assert isinstance(p, EnvDescription) and dataclasses.is_dataclass(p)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.name = "other"
    assert p.action_space == p.opponent_action_space == Discrete(push.NUM_ACTIONS)
    assert (p.learner, p.d2, p.episode_length) == ("dqn", kl_d2_matrix, push.PushConfig().episode_length)
    assert p.obs_labels == push.EGO_OBS_LABELS and p.action_labels == ("action",)
    assert p.joint_action_labels == ("ego_action", "opponent_action")
    assert (p.num_actions, p.opponent_num_actions, p.action_bound) == (5, None, None)
    bound = keep.KeepConfig().max_force
    assert k.action_space == Box(keep.ACTION_LABELS, -bound, bound)
    assert k.opponent_action_space.high == keep.MAX_OPPONENT_FORCE
    assert (k.learner, k.d2, k.num_actions) == ("ppo", sw_d2_matrix, 0)
    assert k.action_bound == keep.KeepConfig().max_force
    assert k.joint_action_labels == ("ego_force_x", "ego_force_y", "opponent_force_x", "opponent_force_y")
    assert (f.learner, f.d2, f.num_actions, f.opponent_num_actions) == ("ppo", kl_d2_matrix, 12, 11)
    assert f.action_space.names == football.GOALKEEPER_ACTION_LABELS and f.takes_pool
    for e in (p, k, f):  # each env's shipped checkpoint is its own
        assert load_checkpoint(e.shipped_checkpoint)[1]["env"] == e.name


def test_unknown_env_is_refused_naming_the_registered_ones():
    with pytest.raises(ValueError, match=r"unknown env 'soccer'; expected one of push, keep, football"):
        env_spec("soccer")


def test_a_taken_name_is_refused_and_the_same_description_is_a_no_op():
    assert register(env_spec("push")) is env_spec("push")
    with pytest.raises(ValueError, match="env 'push' is registered already"):
        register(dataclasses.replace(env_spec("keep"), name="push"))
    with pytest.raises(TypeError):
        register("push")
    with pytest.raises(ValueError, match="learner must be 'dqn' or 'ppo'"):
        dataclasses.replace(env_spec("push"), name="x", learner="sarsa")


CHILD = r'''
import json
import sys
from pathlib import Path

sys.path.insert(0, sys.argv[1])
import envs_user  # the user's module registers "push_copy"; nothing in mpr_ros names it
from mpr_ros.envs import env_names, env_spec
from mpr_ros.policy import load_learner
from mpr_ros.simulation import Simulation, parse_opponents
from mpr_ros.studies.config import StudyConfig

out = {"names": list(env_names())}
try:
    env_spec("soccer")
except ValueError as e:
    out["unknown"] = str(e)
assert env_spec("push_copy") is envs_user.PUSH_COPY
out["opponents"] = [parse_opponents("push_copy", "train"), parse_opponents("push_copy", "0.2,0.4")]


def play(env):
    sim = Simulation(env, "train", 3)
    rows = []
    for _ in range(3):
        _, label, obs = sim.start_episode()
        done, total = False, 0.0
        while not done:
            obs, joint, r, done = sim.step(sim.t % 5)
            total += r
        rows.append([label, total, obs.tolist()])
    return rows


out["same_episodes"] = play("push_copy") == play("push")
settings = dict(methods=("dqn+mpr-nors",), seeds=(0,), total_steps=1000, num_envs=4, test_every=1000,
                test_episodes=2, num_sample=5, mds_episodes=2)
results = []
for env in ("push_copy", "push"):
    cfg = StudyConfig.for_env(env, **settings)
    cfg.validate()
    train_run = env_spec(env).resolve_train_run()
    results.append(train_run(cfg, "dqn+mpr-nors", 0, Path(sys.argv[2]) / env)["final_test_return"])
out["study_returns"] = results
run = Path(sys.argv[2]) / "push_copy" / "runs" / "dqn+mpr-nors" / "seed_0"
out["checkpoint_env"] = load_learner(run / "checkpoint.safetensors", "push_copy")[1]["env"]
print(json.dumps(out))
'''


@pytest.mark.study  # a learning run
def test_a_users_env_registers_from_its_own_module(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run([sys.executable, "-c", CHILD, str(Path(__file__).parent), str(tmp_path)],
                          capture_output=True, text=True, timeout=600, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["names"] == ["push", "keep", "football", "push_copy"]
    assert out["unknown"] == "unknown env 'soccer'; expected one of push, keep, football, push_copy"
    assert out["opponents"] == [list(push.TRAIN_THRESHOLDS), [0.2, 0.4]]
    assert out["same_episodes"] and out["checkpoint_env"] == "push_copy"
    a, b = out["study_returns"]
    assert a == b  # the copy runs Push's study code path (its train_run), with Push's numbers
    run = tmp_path / "push_copy" / "runs" / "dqn+mpr-nors" / "seed_0"
    assert json.loads((run / "result.json").read_text())["final_test_return"] == a


def test_an_empty_checkpoint_is_the_one_the_env_ships():
    assert default_checkpoint() == default_checkpoint("push") == env_spec("push").shipped_checkpoint
    for env in ("keep", "football"):
        assert default_checkpoint(env) == env_spec(env).shipped_checkpoint
    with pytest.raises(ValueError, match=r"checkpoint is empty and env 'beacon' ships none .*checkpoint:="):
        default_checkpoint("beacon")
