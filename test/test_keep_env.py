"""Tests of the Keep env: PettingZoo API, batched vs single-env runs, the puller's rule, bad input."""
import math

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from mpr_ros.envs.keep import (MAX_OPPONENT_FORCE, OBS_DIM, PULLER_REACH, TRAIN_OPPONENTS, KeepBatch,
                               KeepConfig, KeepParallelEnv, Puller, check_opponents, parse_opponent_spec,
                               puller_force, sample_test_opponents)


def test_parallel_api():
    parallel_api_test(KeepParallelEnv(), num_cycles=120)


def test_parallel_env_zero_sum_truncation_and_spaces():
    env = KeepParallelEnv()
    obs, _ = env.reset(seed=3)
    assert obs["keeper"].shape == (OBS_DIM,) and obs["keeper"].dtype == np.float32
    assert env.observation_space("keeper").contains(obs["keeper"])
    puller = Puller(*TRAIN_OPPONENTS[0])
    for t in range(env.config.episode_length):
        pull = puller.act(obs["puller"][None])[0].astype(np.float32)
        assert env.action_space("puller").contains(pull)
        obs, rew, term, trunc, _ = env.step({"keeper": np.zeros(2, np.float32), "puller": pull})
        assert rew["puller"] == -rew["keeper"] and rew["keeper"] < 0
        assert not any(term.values())
        assert all(trunc.values()) == (t == env.config.episode_length - 1)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_batched_and_single_env_runs_agree():
    """N envs stepped as one batch equal N single-env ParallelEnv episodes from the same states."""
    rng = np.random.default_rng(0)
    n, cfg = 5, KeepConfig()
    batch = KeepBatch(n, seed=1)
    obs = batch.reset()
    opponents = sample_test_opponents(n, rng)
    keeper = rng.uniform(-cfg.max_force, cfg.max_force, (cfg.episode_length, n, 2))
    singles = []
    for i in range(n):
        env = KeepParallelEnv()
        env.reset(seed=0)
        env.batch.pos[:] = batch.pos[i]
        singles.append(env)
    batch_returns, single_returns = np.zeros(n), np.zeros(n)
    for t in range(cfg.episode_length):
        pulls = puller_force(obs, opponents)
        for i, env in enumerate(singles):
            o = env.batch.observations()
            np.testing.assert_array_equal(o[0], obs[i])
            _, rew, *_ = env.step({"keeper": keeper[t, i], "puller": Puller(*opponents[i]).act(o)[0]})
            single_returns[i] += rew["keeper"]
        obs, r, done = batch.step(keeper[t], pulls)
        batch_returns += r
    assert done
    np.testing.assert_allclose(batch_returns, single_returns, rtol=0, atol=1e-9)


def test_puller_pulls_toward_its_target_with_its_force():
    p = Puller(45.0, 1.0, 0.5)
    np.testing.assert_allclose(p.target(), [math.sqrt(0.5), math.sqrt(0.5)])
    far = np.array([[-1.0, 0.2, 0.3, 0.0]], np.float32)
    f = p.act(far)[0]
    assert np.linalg.norm(f) == pytest.approx(0.5)
    direction = p.target() - far[0, :2]
    assert np.dot(f, direction) / (np.linalg.norm(f) * np.linalg.norm(direction)) == pytest.approx(1.0)
    near = np.concatenate([p.target() + [PULLER_REACH / 2, 0], [0, 0]])[None]
    assert np.linalg.norm(p.act(near)[0]) == pytest.approx(0.25)  # fades linearly inside the reach
    assert np.all(p.act(np.concatenate([p.target(), [0, 0]])[None]) == 0)


def test_without_a_keeper_the_ball_circles_the_pullers_target():
    """A constant pull toward a point and damping: the light ball overshoots and ends on a circle about the
    target (radius = terminal speed per step, 0.4 at force 1), centred on it."""
    env = KeepBatch(1, KeepConfig(episode_length=400), seed=0)
    obs = env.reset()
    p = Puller(170.0, 2.0, 1.0)
    late = []
    for t in range(400):
        obs, _, _ = env.step(np.zeros((1, 2)), p.act(obs))
        if t >= 200:
            late.append(obs[0, :2])
    late = np.array(late)
    np.testing.assert_allclose(late.mean(axis=0), p.target(), atol=0.02)
    np.testing.assert_allclose(np.linalg.norm(late - p.target(), axis=1), 0.4, atol=0.01)


def test_a_keeper_that_cancels_the_pull_holds_the_ball():
    """The task is never hopeless: the keeper's bound exceeds every test force, so cancelling the pull and
    pushing home keeps the ball near the origin (the README's oracle)."""
    rng = np.random.default_rng(2)
    n = 200
    env = KeepBatch(n, seed=2)
    obs = env.reset()
    opponents = sample_test_opponents(n, rng)
    total = np.zeros(n)
    for _ in range(env.config.episode_length):
        pull = puller_force(obs, opponents)
        keeper = np.clip(-pull - 5 * obs[:, :2] - 2 * obs[:, 2:], -2, 2)
        obs, r, _ = env.step(keeper, pull)
        total += r
    assert total.mean() > -1.0


def test_test_opponents_lie_in_the_papers_ranges():
    opp = sample_test_opponents(10_000, np.random.default_rng(0))
    assert opp[:, 0].min() >= -180 and opp[:, 0].max() < 180
    assert opp[:, 1].min() >= 0 and opp[:, 1].max() < 1
    assert opp[:, 2].min() >= 0.2 and opp[:, 2].max() < 1.7
    check_opponents(opp)


@pytest.mark.parametrize("text, expected", [
    ("(45,1,0.5),(0,1,0.3)", ((45.0, 1.0, 0.5), (0.0, 1.0, 0.3))),
    ("45,1,0.5;170,2,1", ((45.0, 1.0, 0.5), (170.0, 2.0, 1.0))),
    (" ( -90, 1.5, 0.7 ) ", ((-90.0, 1.5, 0.7),)),
])
def test_opponent_specs_parse(text, expected):
    assert parse_opponent_spec(text) == expected


@pytest.mark.parametrize("text, match", [
    ("(45,1)", "malformed opponent spec"),
    ("(45,1,0.5),(0,1", "malformed opponent spec"),
    ("45,1", "expected three numbers"),
    ("45,x,0.5", "expected three numbers"),
    ("", "expected opponents"),
    ("(270,1,0.5)", r"angle must be degrees in \[-180, 180\]"),
    ("(0,-1,0.5)", "distance must be >= 0"),
    ("(0,1,2.5)", r"force must be in \[0, 2\]"),
    ("(0,nan,0.5)", "finite"),
])
def test_bad_opponent_specs_are_named(text, match):
    with pytest.raises(ValueError, match=match):
        parse_opponent_spec(text)


@pytest.mark.parametrize("call, match", [
    (lambda: Puller.of((1.0, 2.0)), "triple"),
    (lambda: Puller("45", 1.0, 0.5), "finite number"),
    (lambda: check_opponents(np.zeros((3, 2))), r"shape \(N, 3\)"),
    (lambda: KeepBatch(2).step(np.zeros((2, 2)), np.zeros((2, 2))), "reset"),
    (lambda: _stepped(np.zeros((2, 3)), np.zeros((2, 2))), r"ego_force must have shape \(2, 2\)"),
    (lambda: _stepped(np.full((2, 2), 2.5), np.zeros((2, 2))), r"ego_force must lie in \[-2, 2\]"),
    (lambda: _stepped(np.full((2, 2), np.nan), np.zeros((2, 2))), "finite"),
    (lambda: _stepped(np.zeros((2, 2)), np.full((2, 2), MAX_OPPONENT_FORCE + 1)), "opponent_force must lie"),
    (lambda: KeepConfig(damping=1.0), "damping"),
    (lambda: KeepParallelEnv(render_mode="human"), "render_mode"),
])
def test_bad_input_is_named(call, match):
    with pytest.raises((ValueError, RuntimeError), match=match):
        call()


def _stepped(ego, opp):
    env = KeepBatch(2, seed=0)
    env.reset()
    return env.step(ego, opp)
