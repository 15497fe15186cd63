"""Tests of 1v1 Football on gfootball: PettingZoo API, round rules, rewards, the not-installed message.

Marked ``football`` (select with ``-m football``). Without the football extra they skip, unless
MPR_FOOTBALL_REQUIRED=1, where a missing gfootball fails them (CI sets it after scripts/football-install).
"""
import subprocess
import sys

import numpy as np
import pytest

from conftest import HIDE_GFOOTBALL, REPO, needs_gfootball
from mpr_ros.envs.football import (GOALKEEPER_ACTION_LABELS, GOALKEEPER_ACTIONS, INSTALL_COMMAND, OBS_DIM,
                                   OBS_LABELS, ROUND_START_X, SHOOT, SHOOTER_ACTION_LABELS, SHOOTER_ACTIONS,
                                   FootballConfig, FootballMatch, FootballNotInstalledError,
                                   FootballParallelEnv)

pytestmark = pytest.mark.football

IDLE = 0
# "right" is towards the opponent's goal in each agent's own frame: for the goalkeeper, towards the shooter.
RIGHT = SHOOTER_ACTION_LABELS.index("right")
KEEPER_RIGHT = GOALKEEPER_ACTION_LABELS.index("right")


def test_action_sets_are_the_papers():
    assert len(SHOOTER_ACTIONS) == len(SHOOTER_ACTION_LABELS) == 11
    assert len(GOALKEEPER_ACTIONS) == len(GOALKEEPER_ACTION_LABELS) == 12
    assert OBS_DIM == len(OBS_LABELS) == 14


@needs_gfootball
def test_action_ids_match_gfootball_names():
    from gfootball.env import football_action_set as fas
    names = [repr(a) for a in fas.action_set_v1]
    assert [names[i] for i in SHOOTER_ACTIONS] == list(SHOOTER_ACTION_LABELS)
    assert [names[i] for i in GOALKEEPER_ACTIONS] == list(GOALKEEPER_ACTION_LABELS)


@needs_gfootball
def test_parallel_api():
    from pettingzoo.test import parallel_api_test
    env = FootballParallelEnv()
    parallel_api_test(env, num_cycles=200)
    env.close()


@pytest.fixture(scope="module")
def match():
    m = FootballMatch(seed=0)
    yield m
    m.close()


def _assert_round_start(shooter_obs, keeper_obs):
    # Own frame: own goal at x = -1. The shooter stands on the edge of the penalty area, the goalkeeper in
    # the middle of his goal, which the shooter sees at x = +1.
    np.testing.assert_allclose(shooter_obs[0:2], [ROUND_START_X, 0.0], atol=0.02)
    np.testing.assert_allclose(keeper_obs[0:2], [-1.0, 0.0], atol=0.02)
    np.testing.assert_allclose(shooter_obs[4:6], [1.0, 0.0], atol=0.02)
    np.testing.assert_allclose(keeper_obs[4:6], [-ROUND_START_X, 0.0], atol=0.02)


@needs_gfootball
def test_idle_rounds_end_on_time_with_plus_one(match):
    shooter, keeper = match.reset(seed=1)
    _assert_round_start(shooter, keeper)
    assert shooter.shape == (OBS_DIM,) and shooter.dtype == np.float32
    cfg = match.config
    ends = []
    for t in range(1, cfg.episode_steps + 1):
        shooter, keeper, reward, outcome, truncated = match.step(IDLE, IDLE)
        assert truncated == (t == cfg.episode_steps)
        if outcome is None:
            assert reward == 0.0
        else:
            ends.append((t, outcome, reward))
            if not truncated:
                _assert_round_start(shooter, keeper)  # the next round has started
    assert ends == [(t, "time", 1.0) for t in range(cfg.round_steps, cfg.episode_steps + 1, cfg.round_steps)]
    assert match.rounds == cfg.episode_steps // cfg.round_steps
    with pytest.raises(RuntimeError, match="reset"):
        match.step(IDLE, IDLE)


@needs_gfootball
def test_goalkeeper_rushing_out_catches_the_ball(match):
    """The shooter dribbles at the goal, the goalkeeper runs at him: rounds end with the ball in his hands."""
    match.reset(seed=2)
    ends = []
    while match.t < match.config.episode_steps:
        shooter, keeper, reward, outcome, truncated = match.step(RIGHT, KEEPER_RIGHT)
        if outcome is not None:
            ends.append((match.t, outcome, reward))
            if outcome == "caught" and not truncated:
                _assert_round_start(shooter, keeper)
    caught = [e for e in ends if e[1] == "caught"]
    assert len(caught) >= len(ends) // 2, ends
    assert all(reward == 1.0 for _, _, reward in ends)
    lengths = np.diff([0] + [t for t, _, _ in ends])
    assert all(length < match.config.round_steps for length, e in zip(lengths, ends) if e[1] == "caught")


def _shoot_rounds(match, seed, run_steps, rounds):
    """A scripted shooter: runs at the goal for run_steps, then shoots; the goalkeeper stays idle."""
    match.reset(seed=seed)
    outcomes = []
    t_round = 0
    while len(outcomes) < rounds:
        if match.t >= match.config.episode_steps:
            match.reset()
        action = RIGHT if t_round < run_steps else SHOOT
        _, _, reward, outcome, _ = match.step(action, IDLE)
        t_round += 1
        if outcome is not None:
            assert reward == (-1.0 if outcome == "goal" else 1.0)
            outcomes.append(outcome)
            t_round = 0
    return outcomes


@needs_gfootball
def test_scripted_shooter_scores_against_idle_goalkeeper(match):
    outcomes = _shoot_rounds(match, seed=3, run_steps=4, rounds=6)
    assert "goal" in outcomes, outcomes
    assert set(outcomes) <= {"goal", "caught", "out", "time"}


@needs_gfootball
def test_shot_wide_ends_the_round_out_with_plus_one(match):
    """Turning to the sideline and shooting sends the ball out of play: the round ends, a save (+1)."""
    top = SHOOTER_ACTION_LABELS.index("top")
    match.reset(seed=0)
    t_round, ends = 0, []
    while match.t < match.config.episode_steps:
        _, _, reward, outcome, _ = match.step(top if t_round < 3 else SHOOT, IDLE)
        t_round += 1
        if outcome is not None:
            ends.append((outcome, reward, t_round))
            t_round = 0
    assert ends and all(e == ("out", 1.0) for e in [(o, r) for o, r, _ in ends]), ends
    assert all(length < match.config.round_steps for _, _, length in ends)


@needs_gfootball
def test_same_seed_same_episode(match):
    def run(seed):
        match.reset(seed=seed)
        rng = np.random.default_rng(7)
        obs = []
        for _ in range(60):
            s, k, _, _, _ = match.step(int(rng.integers(len(SHOOTER_ACTIONS))),
                                       int(rng.integers(len(GOALKEEPER_ACTIONS))))
            obs.append(np.concatenate([s, k]))
        return np.array(obs)
    np.testing.assert_array_equal(run(5), run(5))


@needs_gfootball
def test_engine_core_path_equals_gfootball_wrapper():
    """Stepping the engine core directly gives the wrapper's observations, rewards and outcomes exactly."""
    core, wrapped = FootballMatch(seed=3), FootballMatch(seed=3, wrapper=True)
    rng = np.random.default_rng(0)
    outcomes = set()
    try:
        for episode in range(2):
            for x, y in zip(core.reset(seed=episode), wrapped.reset(seed=episode)):
                np.testing.assert_array_equal(x, y)
            for _ in range(150):
                s, k = int(rng.integers(11)), int(rng.integers(12))
                a, b = core.step(s, k), wrapped.step(s, k)
                np.testing.assert_array_equal(a[0], b[0])
                np.testing.assert_array_equal(a[1], b[1])
                assert a[2:] == b[2:]
                outcomes.add(a[3])
    finally:
        core.close()
        wrapped.close()
    assert {"goal", "caught"} <= outcomes  # the mirrored goalkeeper view was exercised where it matters


@needs_gfootball
def test_parallel_env_rewards_zero_sum_per_round():
    env = FootballParallelEnv()
    env.reset(seed=4)
    rng = np.random.default_rng(4)
    total = {"shooter": 0.0, "goalkeeper": 0.0}
    rounds = 0
    while env.agents:
        actions = {a: int(rng.integers(env.action_space(a).n)) for a in env.agents}
        _, rew, term, trunc, info = env.step(actions)
        assert rew["shooter"] == -rew["goalkeeper"]
        assert not any(term.values())
        outcome = info["goalkeeper"]["round_outcome"]
        assert (rew["goalkeeper"] != 0.0) == (outcome is not None)
        if outcome is not None:
            rounds += 1
            assert rew["goalkeeper"] == (-1.0 if outcome == "goal" else 1.0)
        for a in rew:
            total[a] += rew[a]
    assert rounds == info["goalkeeper"]["rounds"] >= env.config.episode_steps // env.config.round_steps
    env.close()


@needs_gfootball
def test_bad_actions_are_named(match):
    match.reset(seed=0)
    with pytest.raises(ValueError, match="shooter action must be an int in 0..10"):
        match.step(11, IDLE)
    with pytest.raises(ValueError, match="goalkeeper action must be an int in 0..11"):
        match.step(IDLE, -1)


def test_config_rejects_bad_lengths():
    with pytest.raises(ValueError, match="round_steps must be an int >= 1"):
        FootballConfig(round_steps=0)


def test_not_installed_names_the_install_command():
    """Without gfootball the module imports, and building an env raises an error naming the command."""
    code = HIDE_GFOOTBALL + (
        "import mpr_ros.envs.football as f\n"
        "try:\n"
        "    f.FootballParallelEnv()\n"
        "except f.FootballNotInstalledError as e:\n"
        "    print('MESSAGE', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "MESSAGE 1v1 Football needs the football extra" in out.stdout
    assert INSTALL_COMMAND in out.stdout and "Traceback" not in out.stderr


def test_the_football_demo_without_the_extra_is_one_line_naming_the_install_command():
    """``scripts/demo --env football`` (mpr_graph) without gfootball: exit code 1 and one line of output."""
    code = HIDE_GFOOTBALL + "from mpr_ros.nodes.launch import main\nmain(['--env', 'football'])\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 1 and out.stdout == "", (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "needs the football extra" in lines[0] and INSTALL_COMMAND in lines[0], lines


def test_not_installed_bench_prints_message_not_traceback():
    code = HIDE_GFOOTBALL + (
        "import runpy\n"
        "sys.argv = ['football_steps.py', '--steps', '10']\n"
        "runpy.run_path('bench/football_steps.py', run_name='__main__')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 2
    assert INSTALL_COMMAND in out.stderr and "Traceback" not in out.stderr


def test_not_installed_error_is_an_import_error():
    assert issubclass(FootballNotInstalledError, ImportError)
