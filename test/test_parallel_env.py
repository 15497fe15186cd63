"""A PettingZoo ParallelEnv as an mpr_ros env (mpr_ros.envs.parallel): the real mpe2 simple_tag_v3 passes
PettingZoo's own parallel_api_test, its description comes from its spaces, Simulation steps it through the
PettingZoo API with the same episodes for the same seed, episodes end early on termination, and what the
contract cannot carry is refused with one line naming the space."""
import json

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from mpr_ros.distance import kl_d2_matrix, sw_d2_matrix
from mpr_ros.envs import Box, Discrete, env_spec
from mpr_ros.envs import tag_opponents as tag
from mpr_ros.envs.parallel import MAX_OBS_VALUES, ParallelSetup, parse_others, register_parallel
from mpr_ros.simulation import Simulation

TAG = "mpe2.simple_tag_v3:parallel_env"
CONTINUOUS = json.dumps({"continuous_actions": True})
ALL = ",".join(tag.TRAIN + (tag.HELD_OUT,))
SPACES = "parallel_envs:make_env"


def tag_setup(kwargs="{}", name="", **extra):
    return ParallelSetup(TAG, "agent_0", "adversary_0", kwargs, name=name, **extra)


def spaces_setup(name, **kwargs):
    return ParallelSetup(SPACES, "a", "b", json.dumps(kwargs), name=name)


@pytest.mark.parametrize("kwargs", ["{}", CONTINUOUS])
def test_the_wrapped_env_passes_pettingzoos_parallel_api_test(kwargs):
    parallel_api_test(tag_setup(kwargs).make_env(), num_cycles=50)


def test_description_from_the_envs_own_spaces():
    d = register_parallel(tag_setup())
    assert d is env_spec("simple_tag_v3")  # the name comes from the factory's module
    # agent_0 sees its velocity and position, 2 obstacles and 3 adversaries
    assert d.obs_labels == tuple(f"obs_{i}" for i in range(14))
    assert d.action_space == Discrete(5) and d.opponent_action_space == Discrete(5)
    assert (d.episode_length, d.learner, d.d2) == (25, "dqn", kl_d2_matrix)  # mpe2's max_cycles
    assert d.joint_action_labels == ("ego_action", "opponent_action")
    c = register_parallel(tag_setup(json.dumps({"continuous_actions": True, "max_cycles": 12}), "tag_c"))
    labels = tuple(f"action_{i}" for i in range(5))
    assert c.action_space == Box(labels, 0.0, 1.0) and c.opponent_action_space == Box(labels, 0.0, 1.0)
    assert (c.episode_length, c.learner, c.d2) == (12, "ppo", sw_d2_matrix)
    pairs = tag_setup("continuous_actions=true, max_cycles=12", "tag_c")
    assert pairs.kwargs == {"continuous_actions": True, "max_cycles": 12}
    assert register_parallel(pairs) is c
    assert c.joint_action_labels == tuple(f"ego_action_{i}" for i in range(5)) + tuple(
        f"opponent_action_{i}" for i in range(5))
    assert register_parallel(tag_setup(json.dumps({"continuous_actions": True, "max_cycles": 12}),
                                       "tag_c")) is c  # again: the same registration
    named = register_parallel(tag_setup(name="tag_named", obs_labels=tuple(f"v{i}" for i in range(14))))
    assert named.obs_labels[0] == "v0"
    with pytest.raises(ValueError, match="obs_labels has 2 labels, the observation of 'agent_0' has 14"):
        register_parallel(tag_setup(name="tag_bad_labels", obs_labels=("x", "y")))
    with pytest.raises(ValueError, match="registered already as another env"):
        register_parallel(tag_setup(CONTINUOUS))  # simple_tag_v3 is the discrete one


def test_box_bounds_per_dimension_and_images_within_the_limit():
    d = register_parallel(spaces_setup("spaces_per_dim", obs="small_image", action="box_per_dim"))
    assert d.obs_labels == tuple(f"obs_{i}" for i in range(64))  # 8 x 8 x 1, flattened
    assert d.action_space == Box(("action_0", "action_1"), (-1.0, 0.0), (1.0, 2.0))
    assert d.action_space.bounds_text() == "[-1, 1] x [0, 2]"
    sim = Simulation("spaces_per_dim", "parallel_envs:first_action", 0, config="parallel_envs:first_action")
    _, _, obs = sim.start_episode()
    assert obs.shape == (64,) and obs.dtype == np.float64
    _, joint, reward, _ = sim.step([0.5, 1.5])
    assert joint == (0.5, 1.5, 1.0) and reward == 0.5
    with pytest.raises(ValueError, match=r"ego action must be 2 finite values within \[-1, 1\] x \[0, 2\], "
                                         r"got \[0.5, -0.5\]"):
        sim.step([0.5, -0.5])
    with pytest.raises(ValueError, match="Box high has 1 bounds for 2 labels"):
        Box(("x", "y"), 0.0, (1.0,))


@pytest.mark.parametrize("where,space,text", [
    ("obs", "dict", "the observation space of agent 'a' is Dict"),
    ("obs", "tuple", "the observation space of agent 'a' is Tuple"),
    ("obs", "discrete", "the observation space of agent 'a' is Discrete"),
    ("obs", "image", f"Box(0, 255, (64, 64, 3), uint8): 12288 values, more than the {MAX_OBS_VALUES}"),
    ("obs", "graph", "the observation space of agent 'a' is Graph"),
    ("action", "tuple", "the action space of agent 'a' is Tuple"),
    ("action", "multidiscrete", "the action space of agent 'a' is MultiDiscrete"),
    ("action", "multibinary", "the action space of agent 'a' is MultiBinary"),
    ("action", "text", "the action space of agent 'a' is Text"),
    ("action", "dict", "the action space of agent 'a' is Dict"),
    ("action", "discrete_start", "a Discrete action must start at 0"),
    ("action", "box_2d", "a Box action must be one-dimensional"),
    ("action", "box_unbounded", "a Box action needs finite bounds"),
    ("opponent_action", "multidiscrete", "the action space of agent 'b' is MultiDiscrete"),
])
def test_spaces_the_contract_cannot_carry_are_refused_in_one_line_naming_them(where, space, text):
    with pytest.raises(ValueError, match="^[^\n]*$") as err:
        register_parallel(spaces_setup(f"refused_{where}_{space}", **{where: space}))
    assert text in str(err.value)


def test_bad_names_are_refused_naming_what_was_expected():
    cases = [
        (ParallelSetup(TAG, "agent_9", "adversary_0"),
         "ego 'agent_9' is not an agent of simple_tag_v3; its agents: adversary_0, adversary_1, adversary_2, "
         "agent_0"),
        (ParallelSetup(TAG, "agent_0", "agent_0"), "ego and opponent are both 'agent_0'"),
        (ParallelSetup("mpe2.no_such_env_v0:parallel_env", "a", "b"),
         "cannot import factory 'mpe2.no_such_env_v0:parallel_env': No module named 'mpe2.no_such_env_v0'"),
        (ParallelSetup("mpe2.simple_tag_v3:no_env", "a", "b"),
         "cannot import factory 'mpe2.simple_tag_v3:no_env': module mpe2.simple_tag_v3 has no 'no_env'"),
        (ParallelSetup("mpe2.simple_tag_v3", "a", "b"), "factory 'mpe2.simple_tag_v3' is not an import path"),
        (ParallelSetup("parallel_envs:not_parallel", "a", "b"), "returned a object, expected a PettingZoo "
                                                                "ParallelEnv"),
        (ParallelSetup(TAG, "agent_0", "adversary_0", "{continuous_actions: true}"), "is not JSON"),
        (ParallelSetup(TAG, "agent_0", "adversary_0", "continuous_actions"), "'continuous_actions' is not "
                                                                             "key=value"),
        (ParallelSetup(TAG, "agent_0", "adversary_0", '{"no_such_kwarg": 1}'), "no_such_kwarg"),
        (ParallelSetup(SPACES, "a", "b", '{"max_steps_attr": false}'), "give its episode length"),
    ]
    for setup, text in cases:
        with pytest.raises(ValueError) as err:
            register_parallel(setup)
        assert text in str(err.value), (text, str(err.value))


def test_every_other_agent_needs_a_named_policy():
    register_parallel(tag_setup())
    with pytest.raises(ValueError, match="agent 'adversary_1' of simple_tag_v3 has no policy; name one with "
                                         "others:=adversary_1=package.module:name"):
        Simulation("simple_tag_v3", tag.TRAIN[0], 0)
    with pytest.raises(ValueError, match="agent 'adversary_2' of simple_tag_v3 has no policy"):
        Simulation("simple_tag_v3", tag.TRAIN[0], 0, config=f"adversary_1={tag.OTHERS}")
    with pytest.raises(ValueError, match="others names 'agent_0', which is not another agent"):
        Simulation("simple_tag_v3", tag.TRAIN[0], 0, config=f"agent_0={tag.OTHERS},{tag.OTHERS}")
    with pytest.raises(ValueError, match="cannot import opponent 'mpr_ros.envs.tag_opponents:Nobody'"):
        Simulation("simple_tag_v3", "mpr_ros.envs.tag_opponents:Nobody", 0, config=tag.OTHERS)
    with pytest.raises(ValueError, match="'mpr_ros.envs.tag_opponents:MODULE' .for agent 'adversary_0'. is "
                                         "not callable"):
        Simulation("simple_tag_v3", "mpr_ros.envs.tag_opponents:MODULE", 0, config=tag.OTHERS)
    with pytest.raises(ValueError, match="'parallel_envs:NeedsGoal' .for agent 'adversary_1'. cannot make "
                                         "its policy: .*missing 1 required positional argument: 'goal'"):
        Simulation("simple_tag_v3", tag.TRAIN[0], 0, config="parallel_envs:NeedsGoal")
    with pytest.raises(ValueError, match="opponents: 'test' is not an import path"):
        Simulation("simple_tag_v3", "test", 0, config=tag.OTHERS)
    named = f"adversary_1={tag.OTHERS},adversary_2=mpr_ros.envs.tag_opponents:Chase"
    assert parse_others(named) == ({"adversary_1": tag.OTHERS, "adversary_2": tag.TRAIN[0]}, None)
    assert parse_others(f"adversary_1={tag.TRAIN[0]},{tag.OTHERS}") == ({"adversary_1": tag.TRAIN[0]},
                                                                        tag.OTHERS)
    Simulation("simple_tag_v3", tag.TRAIN[0], 0, config=named)


def play(sim, episodes, ego):
    out = []
    for _ in range(episodes):
        e, label, obs = sim.start_episode()
        steps, done = [obs], False
        while not done:
            obs, joint, reward, done = sim.step(ego(obs))
            steps.append((joint, reward, obs))
        out.append((label, steps))
    return out


def _same(a, b):
    return len(a) == len(b) and all(
        la == lb and all(np.array_equal(np.asarray(x[-1] if isinstance(x, tuple) else x),
                                        np.asarray(y[-1] if isinstance(y, tuple) else y))
                         and (not isinstance(x, tuple) or x[:2] == y[:2]) for x, y in zip(sa, sb))
        for (la, sa), (lb, sb) in zip(a, b))


@pytest.mark.parametrize("kwargs", ["{}", CONTINUOUS])
def test_same_seed_same_episodes_through_the_pettingzoo_api(kwargs):
    d = register_parallel(tag_setup(kwargs, name=f"tag_seed_{len(kwargs)}"))
    ego = tag.FleeEgo(d.action_space)

    def run(seed):
        return play(Simulation(d.name, ALL, seed, config=tag.OTHERS), 4, ego)
    first, again, other = run(3), run(3), run(4)
    assert _same(first, again)
    assert not _same(first, other)
    for label, steps in first:
        assert label in ("Chase", "Guard", "Flee", "RandomWalk", "Stalk")
        assert len(steps) == 26  # obs_0 and 25 steps (max_cycles)
        joint = steps[1][0]
        assert len(joint) == (2 if d.discrete else 10)
        assert all(np.isfinite(joint))


def test_episodes_that_the_env_ends_early_end_with_their_real_steps():
    d = register_parallel(spaces_setup("spaces_early", end_at=3, max_cycles=6))
    sim = Simulation(d.name, "parallel_envs:first_action", 0, config="parallel_envs:first_action")
    assert sim.episode_length == 6
    episodes = play(sim, 2, lambda obs: 2)
    assert [len(steps) - 1 for _, steps in episodes] == [3, 3]
    assert episodes[0][1][1][:2] == ((2, 1), 2.0)
    # and mpe2's own early end: every good agent caught ends the episode (terminate_on_success)
    caught = register_parallel(tag_setup(json.dumps({"terminate_on_success": True, "max_cycles": 200}),
                                         "tag_caught"))
    sim = Simulation(caught.name, tag.TRAIN[0], 0, config=tag.TRAIN[0])  # every adversary chases
    lengths = [len(steps) - 1 for _, steps in play(sim, 3, lambda obs: 0)]  # a still good agent
    assert all(n < 200 for n in lengths), lengths


@pytest.mark.parametrize("kwargs", ["{}", CONTINUOUS])
def test_the_tag_opponents_behave_distinctly(kwargs):
    """Each opponent against the same fleeing ego and the same seeds: its mean distance to the good agent
    tells them apart (Chase closest, Flee farthest, the held-out Stalk between Chase and Guard)."""
    d = register_parallel(tag_setup(kwargs, name=f"tag_behave_{len(kwargs)}"))
    ego = tag.FleeEgo(d.action_space)
    distance = {}
    for path in tag.TRAIN + (tag.HELD_OUT,):
        sim = Simulation(d.name, path, 0, config=tag.OTHERS)
        env = sim._core._env
        dist = []
        for _ in range(4):
            _, _, obs = sim.start_episode()
            done = False
            while not done:
                obs, _, _, done = sim.step(ego(obs))
                world = env.unwrapped.world
                dist.append(np.hypot(*(world.agents[0].state.p_pos - world.agents[3].state.p_pos)))
        distance[path.partition(":")[2]] = float(np.mean(dist))
    assert distance["Chase"] < min(distance["Flee"], distance["RandomWalk"]), distance
    assert distance["Flee"] > max(distance["Chase"], distance["Guard"], distance["Stalk"]), distance
    assert distance["Chase"] < distance["Stalk"] < distance["Guard"], distance
