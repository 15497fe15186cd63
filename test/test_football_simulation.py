"""Football in the Simulation (what simulator_bridge runs): pool shooters as opponents, determinism, bad
actions and opponents named, a football checkpoint loaded, gfootball imported only for Football.

Marked ``football``; the tests that build a match skip without the extra unless MPR_FOOTBALL_REQUIRED=1.
"""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import HIDE_GFOOTBALL, needs_gfootball
from football_helpers import damaged_pool, make_ego_checkpoint, make_pool
from mpr_ros.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from mpr_ros.envs import football
from mpr_ros.policy import load_learner
from mpr_ros.simulation import Simulation, env_spec, evaluate_in_process, parse_opponents

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.football


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    return make_pool(tmp_path_factory.mktemp("football_pool"), (3, 4))


def test_spec_and_opponents():
    spec = env_spec("football")
    assert spec.obs_labels == football.OBS_LABELS and spec.action_labels == ("action",)
    assert spec.joint_action_labels == ("ego_action", "opponent_action")
    assert (spec.num_actions, spec.opponent_num_actions, spec.action_bound) == (12, 11, None)
    assert parse_opponents("football", "train") == (0, 0, 1, 2)
    assert parse_opponents("football", "test") == (3, 4, 5, 6, 7, 8, 9)
    assert parse_opponents("football", "5") == (5,)
    assert parse_opponents("football", " 3, 4") == parse_opponents("football", "pi_3,pi_4") == (3, 4)
    assert parse_opponents("football", [3, np.int64(4)]) == (3, 4)
    for bad in ("x", "", "1.5", "-1", "3,,4", [True], [2.0]):
        with pytest.raises(ValueError, match="football opponents must be 'train' .* 'test' .* comma list"):
            parse_opponents("football", bad)
    with pytest.raises(ValueError, match="unknown shooter id 42 .* shooters 0..9"):
        parse_opponents("football", "3,42")
    with pytest.raises(ValueError, match="pool is for env 'football'"):
        Simulation("push", "test", 0, pool="/nonexistent")


def _play(sim, episodes, actions_seed):
    rng = np.random.default_rng(actions_seed)
    trace = []
    for _ in range(episodes):
        e, label, obs = sim.start_episode()
        steps = [(label, obs)]
        done = False
        while not done:
            obs, joint, reward, done = sim.step(int(rng.integers(12)))
            steps.append((joint, reward, obs))
        trace.append(steps)
    return trace


@needs_gfootball
def test_same_seed_same_episodes(pool):
    a, b, c = (Simulation("football", "3,4", seed, pool=pool) for seed in (1, 1, 2))
    assert (a.episode_length, a.dt) == (150, pytest.approx(0.1))
    ta, tb, tc = _play(a, 2, 0), _play(b, 2, 0), _play(c, 2, 0)
    for ea, eb in zip(ta, tb):
        assert ea[0][0] == eb[0][0] and ea[0][0] in ("pi_3", "pi_4")
        np.testing.assert_array_equal(ea[0][1], eb[0][1])
        assert [s[:2] for s in ea[1:]] == [s[:2] for s in eb[1:]]
        np.testing.assert_array_equal(np.array([s[2] for s in ea[1:]]), np.array([s[2] for s in eb[1:]]))
    episode = ta[0]
    assert len(episode) == 151 and episode[0][1].shape == (14,) and episode[0][1].dtype == np.float32
    assert all(0 <= g < 12 and 0 <= s < 11 for (g, s), _, _ in episode[1:])
    assert {r for _, r, _ in episode[1:]} <= {-1.0, 0.0, 1.0} and any(r for _, r, _ in episode[1:])
    assert [s[:2] for e in ta for s in e[1:]] != [s[:2] for e in tc for s in e[1:]]  # another seed
    for sim in (a, b, c):
        sim.close()


@needs_gfootball
def test_bad_ego_action_is_named(pool):
    sim = Simulation("football", "3", 0, pool=pool)
    with pytest.raises(RuntimeError, match="start_episode"):
        sim.step(0)
    sim.start_episode()
    for bad in (12, -1, 2.5, True, np.array([1, 2]), "3"):
        with pytest.raises(ValueError, match=r"ego action must be an int goalkeeper action in 0\.\.11 "
                                             r"\(idle, left, .*sliding\)"):
            sim.step(bad)
    assert sim.t == 0
    sim.step(np.int64(11))
    assert sim.t == 1
    sim.close()


@needs_gfootball
def test_unknown_shooter_and_damaged_pool_files_are_named(pool, tmp_path):
    with pytest.raises(ValueError, match=f"shooter id 5 is not in the pool {pool} \\(it holds 3, 4"):
        Simulation("football", "3,5", 0, pool=pool)
    bad = damaged_pool(pool, tmp_path / "bad")
    with pytest.raises(CheckpointError, match="shooter pi_3 of the pool .*shooter_3.safetensors is not a "
                                              "readable safetensors file.*expected a shooter file"):
        Simulation("football", "3", 0, pool=bad)
    with pytest.raises(CheckpointError, match="shooter_4.safetensors is not a football shooter"):
        Simulation("football", "4", 0, pool=bad)
    with pytest.raises(ValueError, match="shooter id 3 is not in the pool"):
        Simulation("football", "3", 0, pool=tmp_path / "missing")


@needs_gfootball
def test_football_checkpoint_plays_in_process(pool, tmp_path):
    torch.set_num_threads(1)
    ckpt = make_ego_checkpoint(tmp_path / "ego.safetensors", pool)
    learner, meta = load_learner(ckpt, "football")
    assert learner.discrete and learner.phi is not None
    assert meta["opponents"] == ["pi_0", "pi_0", "pi_1", "pi_2"]
    first = evaluate_in_process(learner, Simulation("football", "3,4", 3, pool=pool), 2)
    assert first == evaluate_in_process(learner, Simulation("football", "3,4", 3, pool=pool), 2)
    assert all(r == int(r) for r in first)  # sums of +-1 per round
    plain_ckpt = make_ego_checkpoint(tmp_path / "plain.safetensors", pool, method="ppo")
    plain, _ = load_learner(plain_ckpt, "football")
    assert plain.phi is None
    tensors, meta = load_checkpoint(ckpt)
    for change, what in (({"action_labels": list(football.SHOOTER_ACTION_LABELS)}, "action labels"),
                         ({"action_bound": 1.0}, "action_bound"), ({"env": "keep"}, "for env 'keep'")):
        other = tmp_path / "other.safetensors"
        save_checkpoint(other, tensors, {**meta, **change})
        with pytest.raises(CheckpointError, match=what):
            load_learner(other, "football")


def test_gfootball_is_imported_only_for_football():
    code = ("import sys\n"
            "from mpr_ros.simulation import Simulation\n"
            "from mpr_ros.policy import load_learner\n"
            "Simulation('push', 'test', 0).start_episode()\n"
            "Simulation('keep', 'test', 0).start_episode()\n"
            "loaded = [m for m in sys.modules if m.startswith(('gfootball', 'gym.'))]\n"
            "assert not loaded, f'gfootball imported: {loaded}'\n"
            + HIDE_GFOOTBALL +
            "from mpr_ros.envs.football import FootballNotInstalledError\n"
            "try:\n"
            "    Simulation('football', 'test', 0)\n"
            "except FootballNotInstalledError as e:\n"
            "    print('MESSAGE', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "MESSAGE 1v1 Football needs the football extra" in out.stdout
    assert football.INSTALL_COMMAND in out.stdout
