"""Tests of the Push env: PettingZoo API, agreement with mpe2 simple_push_v3, batching, rule, rewards."""
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from mpr_ros.envs.push import (DEFENDER_EPS, NUM_ACTIONS, OBS_DIM, TEST_THRESHOLD, TRAIN_THRESHOLDS, Defender,
                               PushBatch, PushConfig, PushParallelEnv, defender_action)


def test_parallel_api():
    parallel_api_test(PushParallelEnv(), num_cycles=60)


def test_parallel_env_zero_sum_and_truncation():
    env = PushParallelEnv()
    obs, infos = env.reset(seed=3)
    assert obs["attacker"].shape == (OBS_DIM,) and obs["attacker"].dtype == np.float32
    assert env.observation_space("attacker").contains(obs["attacker"])
    for t in range(env.config.episode_length):
        obs, rew, term, trunc, info = env.step({"attacker": 2, "defender": 1})
        assert rew["defender"] == -rew["attacker"]
        assert not any(term.values())
        assert all(trunc.values()) == (t == env.config.episode_length - 1)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def _mpe_env():
    from mpe2 import simple_push_v3
    env = simple_push_v3.parallel_env(max_cycles=25, continuous_actions=False, dynamic_rescaling=False)
    env.reset(seed=0)
    return env


def test_mpe2_defaults_are_mpe_simple_push_config():
    cfg = PushConfig.mpe_simple_push()
    world = _mpe_env().unwrapped.world
    agents = {a.name: a for a in world.agents}
    for ours, name in (("attacker", "agent_0"), ("defender", "adversary_0")):
        a = agents[name]
        assert a.size == getattr(cfg, f"{ours}_size")
        assert a.mass == getattr(cfg, f"{ours}_mass")
        assert a.accel == getattr(cfg, f"{ours}_accel")
        assert a.max_speed == getattr(cfg, f"{ours}_max_speed")
        assert a.u_noise is None and a.collide and a.movable
    assert all(lm.size == cfg.landmark_size and not lm.collide for lm in world.landmarks)
    assert (world.dt, world.damping, world.contact_force, world.contact_margin) == \
        (cfg.dt, cfg.damping, cfg.contact_force, cfg.contact_margin)
    assert cfg.episode_length == 25


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_agrees_with_mpe2_simple_push(seed):
    rng = np.random.default_rng(seed)
    cfg = PushConfig.mpe_simple_push()
    env = _mpe_env()
    world = env.unwrapped.world
    agents = {a.name: a for a in world.agents}
    att, dfd = agents["agent_0"], agents["adversary_0"]

    pos = rng.uniform(-1, 1, size=(2, 2))
    if seed % 2 == 0:
        # Overlapping starts exercise the contact force, the part most easily got wrong.
        pos[1] = pos[0] + rng.uniform(-0.05, 0.05, size=2)
    vel = rng.uniform(-0.5, 0.5, size=(2, 2))
    batch = PushBatch(1, cfg)
    batch.reset()
    batch.pos[0], batch.vel[0] = pos, vel
    att.state.p_pos, att.state.p_vel = pos[0].copy(), vel[0].copy()
    dfd.state.p_pos, dfd.state.p_vel = pos[1].copy(), vel[1].copy()
    for lm in world.landmarks:
        lm.state.p_pos = np.zeros(2)

    collided = False
    for t in range(25):
        a, b = rng.integers(0, NUM_ACTIONS, size=2)
        mpe_obs, mpe_rew, _, mpe_trunc, _ = env.step({"agent_0": a, "adversary_0": b})
        ego, _, rew, truncated = batch.step(np.array([a]), np.array([b]))
        np.testing.assert_allclose(batch.pos[0, 0], att.state.p_pos, rtol=0, atol=1e-6)
        np.testing.assert_allclose(batch.pos[0, 1], dfd.state.p_pos, rtol=0, atol=1e-6)
        np.testing.assert_allclose(batch.vel[0, 0], att.state.p_vel, rtol=0, atol=1e-6)
        np.testing.assert_allclose(batch.vel[0, 1], dfd.state.p_vel, rtol=0, atol=1e-6)
        # mpe2 agent_0 obs: [vel 0:2, goal - pos 2:4, ..., other agent - pos -2:].
        o = mpe_obs["agent_0"]
        np.testing.assert_allclose(ego[0], np.concatenate([o[2:4], o[-2:], o[0:2]]), rtol=0, atol=1e-6)
        assert rew[0] == pytest.approx(mpe_rew["agent_0"], abs=1e-6)
        assert truncated == mpe_trunc["agent_0"]
        dist = np.linalg.norm(att.state.p_pos - dfd.state.p_pos)
        collided |= dist < cfg.attacker_size + cfg.defender_size
    if seed % 2 == 0:
        assert collided


def test_batched_matches_single_runs():
    n = 7
    cfg = PushConfig()
    batch = PushBatch(n, cfg, seed=11)
    batch.reset()
    batch.pos[:3, 1] = batch.pos[:3, 0] + 0.05
    batch.vel[:] = np.random.default_rng(1).uniform(-1, 1, size=batch.vel.shape)
    opp = batch.observations()[1]
    singles = []
    for i in range(n):
        s = PushBatch(1, cfg)
        s.reset()
        s.pos[0], s.vel[0] = batch.pos[i], batch.vel[i]
        singles.append(s)
    d = np.array([0.1, 0.3, 0.5, 0.75, 1.0, 0.0, 2.0])
    rng = np.random.default_rng(5)
    for _ in range(cfg.episode_length):
        ego_a = rng.integers(0, NUM_ACTIONS, size=n)
        opp_a = defender_action(opp, d)
        ego, opp, rew, trunc = batch.step(ego_a, opp_a)
        for i, s in enumerate(singles):
            s_opp = s.observations()[1]
            assert defender_action(s_opp, d[i])[0] == opp_a[i]
            s_ego, s_opp, s_rew, s_trunc = s.step(ego_a[i:i + 1], opp_a[i:i + 1])
            np.testing.assert_array_equal(s.pos[0], batch.pos[i])
            np.testing.assert_array_equal(s.vel[0], batch.vel[i])
            np.testing.assert_array_equal(s_ego[0], ego[i])
            assert s_rew[0] == rew[i] and s_trunc == trunc
    assert trunc
    with pytest.raises(RuntimeError, match="reset"):
        batch.step(ego_a, opp_a)


def _defender_obs(attacker, own, vel=(0.0, 0.0)):
    return np.array([[*attacker, *own, *vel]], dtype=np.float32)


def test_defender_far_goes_to_target():
    # Attacker 0.8 from the target, beyond d=0.5: defender at (0.3, -0.1) heads for the origin along -x.
    assert defender_action(_defender_obs((0.8, 0.0), (0.3, -0.1)), 0.5)[0] == 1
    assert defender_action(_defender_obs((0.8, 0.0), (0.1, -0.4)), 0.5)[0] == 4


def test_defender_near_chases_attacker():
    # Attacker 0.3 from the target, within d=0.5: defender at the origin heads for the attacker.
    assert defender_action(_defender_obs((0.0, 0.3), (0.0, 0.0)), 0.5)[0] == 4
    assert defender_action(_defender_obs((-0.2, 0.1), (0.0, 0.0)), 0.5)[0] == 1
    assert defender_action(_defender_obs((0.1, -0.25), (0.0, 0.0)), 0.5)[0] == 3
    assert defender_action(_defender_obs((0.3, 0.0), (0.0, 0.0)), 0.5)[0] == 2


def test_defender_idles_at_goal_and_vectorizes():
    on_target = _defender_obs((0.9, 0.9), (DEFENDER_EPS / 2, 0.0))
    assert defender_action(on_target, 0.5)[0] == 0
    obs = np.concatenate([_defender_obs((0.4, 0.0), (0.0, 0.2))] * 2)
    # Same state, different thresholds: d=0.3 guards the target (-y), d=1.0 chases the attacker (+x).
    np.testing.assert_array_equal(defender_action(obs, np.array([0.3, 1.0])), [3, 2])
    assert defender_action(obs, 0.3).dtype == np.int64
    assert Defender(TEST_THRESHOLD).label == "d=0.5"
    assert [Defender(d).label for d in TRAIN_THRESHOLDS] == ["d=0.1", "d=0.3", "d=0.75", "d=1"]
    np.testing.assert_array_equal(Defender(1.0).act(obs), [2, 2])


def _batch_at(attacker, defender, cfg=PushConfig()):
    batch = PushBatch(1, cfg)
    batch.reset()
    batch.pos[0] = [attacker, defender]
    batch.vel[0] = 0.0
    return batch


def test_reward_touch_and_collision():
    cfg = PushConfig()
    zero = np.zeros(1, dtype=np.int64)
    _, _, rew, _ = _batch_at((0.03, 0.0), (0.9, 0.9)).step(zero, zero)
    assert rew[0] == pytest.approx(-0.03 + cfg.touch_reward, abs=1e-6)
    _, _, rew, _ = _batch_at((0.6, 0.0), (0.6, 0.1)).step(zero, zero)
    # The contact force moves them only from the next step on (position uses the old velocity).
    assert rew[0] == pytest.approx(-0.6 - cfg.collision_penalty, abs=1e-6)
    _, _, rew, _ = _batch_at((0.6, 0.0), (0.0, 0.6)).step(zero, zero)
    assert rew[0] == pytest.approx(-0.6, abs=1e-6)


def test_actions_push_in_mpe_directions():
    cfg = PushConfig()
    for action, direction in enumerate([(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]):
        batch = _batch_at((0.5, 0.5), (-0.5, -0.5))
        batch.step(np.array([action]), np.array([action]))
        expected = np.array(direction) * cfg.attacker_accel / cfg.attacker_mass * cfg.dt
        np.testing.assert_allclose(batch.vel[0, 0], expected, atol=1e-9)
        expected = np.array(direction) * cfg.defender_accel / cfg.defender_mass * cfg.dt
        np.testing.assert_allclose(batch.vel[0, 1], expected, atol=1e-9)


def test_speed_clamp():
    cfg = PushConfig()
    batch = _batch_at((0.5, 0.5), (-0.5, -0.5))
    batch.vel[0] = [[3.0, 0.0], [0.0, -3.0]]
    batch.step(np.array([2]), np.array([3]))
    np.testing.assert_allclose(np.linalg.norm(batch.vel[0], axis=1),
                               [cfg.attacker_max_speed, cfg.defender_max_speed])


def test_defender_starts_on_the_target_and_the_attacker_where_a_uniform_start_puts_it():
    guarded = PushBatch(500, seed=3)
    guarded.reset()
    uniform = PushBatch(500, PushConfig(defender_start="uniform"), seed=3)
    uniform.reset()
    np.testing.assert_array_equal(guarded.pos[:, 1], np.zeros((500, 2)))
    np.testing.assert_array_equal(guarded.pos[:, 0], uniform.pos[:, 0])
    for pos in (uniform.pos[:, 0], uniform.pos[:, 1]):
        assert np.abs(pos).max() <= 1.0 and pos.std(axis=0).min() > 0.5  # uniform on [-1, 1]^2: std 0.58


def test_a_guarding_defender_waits_on_the_target_until_the_attacker_comes_within_d():
    # attacker idle at distance 0.6 from the target: d = 0.5 never leaves, d = 0.75 goes for it at once
    for d, moves in ((0.5, False), (0.75, True)):
        batch = PushBatch(1, seed=0)
        batch.reset()
        batch.pos[0, 0] = (0.6, 0.0)
        _, opp = batch.observations()
        for _ in range(5):
            _, opp, _, _ = batch.step(np.zeros(1, dtype=np.int64), defender_action(opp, d))
        assert (np.linalg.norm(batch.pos[0, 1]) > 0.05) == moves


@pytest.mark.parametrize("action, match", [
    (np.zeros(3, dtype=np.int64), r"shape \(2,\)"),
    (np.zeros((2, 1), dtype=np.int64), r"shape \(2,\)"),
    (np.array([0, 5]), r"0\.\.4"),
    (np.array([-1, 0]), r"0\.\.4"),
    (np.array([0.0, 1.0]), "integers"),
])
def test_bad_actions_raise(action, match):
    batch = PushBatch(2, seed=0)
    batch.reset()
    ok = np.zeros(2, dtype=np.int64)
    with pytest.raises(ValueError, match="ego_action.*" + match):
        batch.step(action, ok)
    with pytest.raises(ValueError, match="defender_action.*" + match):
        batch.step(ok, action)


def test_bad_construction_raises():
    for n in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="num_envs"):
            PushBatch(n)
    with pytest.raises(ValueError, match="damping"):
        PushConfig(damping=1.0)
    with pytest.raises(ValueError, match="defender_size"):
        PushConfig(defender_size=0.0)
    with pytest.raises(ValueError, match="defender_start must be one of"):
        PushConfig(defender_start="random")
    with pytest.raises(ValueError, match="render_mode"):
        PushParallelEnv(render_mode="human")
    with pytest.raises(RuntimeError, match="reset"):
        PushBatch(1).step(np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64))


@pytest.mark.parametrize("d", [-0.1, float("nan"), float("inf")])
def test_bad_threshold_raises(d):
    with pytest.raises(ValueError, match="threshold d"):
        Defender(d)
    with pytest.raises(ValueError, match="threshold d"):
        defender_action(np.zeros((1, 6), dtype=np.float32), d)
    with pytest.raises(ValueError, match="threshold d"):
        defender_action(np.zeros((2, 6), dtype=np.float32), np.array([0.5, d]))


def _episode(seed):
    batch = PushBatch(4, seed=seed)
    ego, opp = batch.reset()
    rng = np.random.default_rng(seed)
    frames = [ego]
    truncated = False
    while not truncated:
        ego, opp, rew, truncated = batch.step(rng.integers(0, NUM_ACTIONS, size=4), defender_action(opp, 0.5))
        frames += [ego, rew]
    return frames


def test_same_seed_same_episode():
    a, b, c = _episode(7), _episode(7), _episode(8)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])
    env = PushParallelEnv()
    first = env.reset(seed=3)[0]["attacker"]
    env.reset(seed=4)
    np.testing.assert_array_equal(env.reset(seed=3)[0]["attacker"], first)
