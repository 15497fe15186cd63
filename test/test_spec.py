"""The env spec travels with the data: a description as a JSON-able dict and back, bags and checkpoints that
carry it, the trainer and the encoder that need nothing else (issue 12, part 3). Plain pytest, no graph
(test_spec_graph.py runs encoder_node and the online trainer on a spec of no registered env).
"""
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from rclpy.serialization import serialize_message

from msg_bridge.bag import BagWriter, read_bag, read_spec
from msg_bridge.contract import env_spec_message, episode_event, pack_step, parse_env_spec
from msg_bridge.errors import ContractError
from msg_bridge.qos import LATCHED_QOS, STEP_QOS
from mpr_ros.checkpoint import CheckpointError, load_checkpoint, load_checkpoint_bytes
from mpr_ros.distance import kl_d2_matrix, sw_d2_matrix
from mpr_ros.envs import (Box, Discrete, EnvDescription, SpecError, check_spec, checkpoint_spec,
                          describe_spec, description_from_spec, env_names, env_spec, resolve_spec, spec_dict,
                          spec_identity)
from mpr_ros.episodes import Episode
from mpr_ros.fit import FitConfig
from mpr_ros.nodes.bag_training import bag_specs, fit_from_bags
from mpr_ros.nodes.trainer_node import offline_main
from mpr_ros.policy import REPRESENTATION_ONLY, SHIPPED_CHECKPOINT, load_encoder, load_learner
from mpr_ros.representation import PhiConfig

REPO = Path(__file__).resolve().parents[1]
F64, STATUS, STRING = ("std_msgs/msg/Float64MultiArray", "diagnostic_msgs/msg/DiagnosticStatus",
                       "std_msgs/msg/String")

# A made-up env that mpr_ros does not register: a beacon the ego steers to while the opponent, of three
# kinds, pushes it around; discrete actions of different sizes for the two agents.
BEACON = {"version": 1, "name": "beacon", "obs_labels": ["beacon_dx", "beacon_dy", "last_push"],
          "action_space": {"kind": "discrete", "n": 3, "names": ["left", "stay", "right"]},
          "opponent_action_space": {"kind": "discrete", "n": 4, "names": []},
          "episode_length": 12, "learner": "dqn", "opponents": ["calm", "pusher", "wild"]}
OPPONENT_PROBS = {"calm": [0.85, 0.05, 0.05, 0.05], "pusher": [0.05, 0.85, 0.05, 0.05],
                  "wild": [0.25, 0.25, 0.25, 0.25]}
SMALL = FitConfig(epochs=3, batch_size=16, seed=0, phi=PhiConfig(hidden_size=16, embedding_dim=8))


def beacon_episodes(per_label: int, seed: int, labels=("calm", "pusher", "wild")) -> list[Episode]:
    """Episodes whose last observation value is the opponent's previous push: phi can tell the kinds."""
    rng = np.random.default_rng(seed)
    out = []
    for label in labels:
        for _ in range(per_label):
            t_len = BEACON["episode_length"]
            opp = rng.choice(4, size=t_len, p=OPPONENT_PROBS[label])
            ego = rng.integers(0, 3, size=t_len)
            obs = np.zeros((t_len + 1, 3))
            obs[:, :2] = rng.normal(size=(t_len + 1, 2))
            obs[1:, 2] = opp - 1.5
            out.append(Episode(obs, ego, opp, label, len(out), float(rng.normal())))
    return out


def write_bag(path, episodes, spec: dict | None, env: str, ns: str = "/mpr"):
    """Episodes in the contract's layout, as simulator_bridge publishes them: env_spec first (latched)."""
    description = description_from_spec(spec) if spec is not None else env_spec(env)
    with BagWriter(path) as bag:
        channels, clock = {}, [1000]

        def write(topic, type_name, msg, qos=STEP_QOS):
            if topic not in channels:
                channels[topic] = bag.add_topic(f"{ns}/{topic}", type_name, [qos])
            bag.write(channels[topic], serialize_message(msg), clock[0], clock[0])
            clock[0] += 1

        if spec is not None:
            write("env_spec", STRING, env_spec_message(spec), LATCHED_QOS)
        for e, ep in enumerate(episodes):
            t_len = ep.obs.shape[0] - 1
            write("episode", STATUS, episode_event("episode_start", e, ep.label, env, t_len))
            for t in range(t_len + 1):
                write("observation", F64, pack_step(e, t, description.obs_labels, ep.obs[t]))
                if t < t_len:
                    write("joint_action", F64, pack_step(e, t, description.joint_action_labels,
                                                         [ep.actions[t], ep.opponent_actions[t]]))
            write("episode", STATUS, episode_event("episode_end", e, ep.label, env, t_len, ep.ret, t_len))
    return path


# --- the spec as data ------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["push", "keep", "football"])
def test_builtin_specs_round_trip_exactly(name):
    description = env_spec(name)
    spec = spec_dict(description)
    text = json.dumps(spec)
    rebuilt = description_from_spec(json.loads(text))
    assert spec_dict(rebuilt) == spec and json.dumps(spec_dict(rebuilt)) == text
    for attr in ("name", "obs_labels", "action_space", "opponent_action_space", "episode_length", "learner",
                 "action_labels", "joint_action_labels", "num_actions", "opponent_num_actions",
                 "action_bound", "discrete"):
        assert getattr(rebuilt, attr) == getattr(description, attr), attr
    assert rebuilt.d2 is description.d2  # kl for Push and Football, sw for Keep
    assert rebuilt.simulator is None and rebuilt.shipped_checkpoint is None  # no env code
    with pytest.raises(ValueError, match="spec only"):
        rebuilt.resolve_train_run()(None)
    assert resolve_spec(spec) is description  # a registered env of the same identity: its own description


@pytest.mark.parametrize("kwargs", ["{}", '{"continuous_actions": true}'])
def test_a_pettingzoo_description_built_at_run_time_round_trips(kwargs):
    from mpr_ros.envs.parallel import ParallelSetup, describe_parallel

    description = describe_parallel(ParallelSetup("mpe2.simple_tag_v3:parallel_env", "agent_0", "adversary_0",
                                                  kwargs))
    spec = json.loads(json.dumps(spec_dict(description)))
    rebuilt = description_from_spec(spec)
    assert spec_dict(rebuilt) == spec and rebuilt.d2 is description.d2
    assert rebuilt.action_space == description.action_space
    assert rebuilt.opponent_action_space == description.opponent_action_space


def test_a_hand_made_spec_round_trips_and_gets_the_d2_of_its_action_type():
    assert "beacon" not in env_names()
    beacon = description_from_spec(BEACON)
    assert spec_dict(beacon) == BEACON and beacon.d2 is kl_d2_matrix
    assert beacon.action_space == Discrete(3, ("left", "stay", "right"))
    assert beacon.joint_action_labels == ("ego_action", "opponent_action")
    assert beacon.parse_opponents("train") == ("calm", "pusher", "wild")
    assert resolve_spec(BEACON).simulator is None
    # continuous actions, bounds one per label or one for all, kept as given
    arm = {**BEACON, "name": "arm", "learner": "ppo", "episode_length": None, "opponents": [],
           "action_space": {"kind": "box", "labels": ["torque", "grip"], "low": [-1.5, 0], "high": [1.5, 1]},
           "opponent_action_space": {"kind": "box", "labels": ["fx", "fy"], "low": -3, "high": 3}}
    rebuilt = description_from_spec(json.loads(json.dumps(arm)))
    assert rebuilt.action_space == Box(("torque", "grip"), (-1.5, 0.0), (1.5, 1.0))
    assert rebuilt.d2 is sw_d2_matrix
    assert rebuilt.opponent_action_space == Box(("fx", "fy"), -3.0, 3.0)
    assert rebuilt.joint_action_labels == ("ego_torque", "ego_grip", "opponent_fx", "opponent_fy")
    assert spec_dict(rebuilt) == {**arm, "action_space": {**arm["action_space"], "low": [-1.5, 0.0]},
                                  "opponent_action_space": {**arm["opponent_action_space"], "low": -3.0,
                                                            "high": 3.0}}
    assert "Box(torque, grip in [-1.5, 1.5] x [0, 1])" in describe_spec(arm)
    # any EnvDescription, built at run time (as a PettingZoo env's is), goes through the same functions
    made = dataclasses.replace(env_spec("keep"), name="keep_at_run_time")
    assert description_from_spec(spec_dict(made)).opponent_action_space == made.opponent_action_space
    assert isinstance(made, EnvDescription)


def _with(path: str, value):
    spec = json.loads(json.dumps(BEACON))
    *parents, last = path.split(".")
    target = spec
    for p in parents:
        target = target[p]
    if value is KeyError:
        del target[last]
    else:
        target[last] = value
    return spec


@pytest.mark.parametrize("path, value, message", [
    ("version", 2, "version must be 1"),
    ("version", KeyError, r"lacks field\(s\) \['version'\]"),
    ("colour", "red", r"unknown field\(s\) \['colour'\]"),
    ("name", "", "name must be a non-empty string"),
    ("obs_labels", [], "obs_labels must be a list"),
    ("obs_labels", ["a", "a"], "obs_labels must be unique labels"),
    ("obs_labels", ["a,b"], r"obs_labels\[0\] must be .*without commas"),
    ("obs_labels", ["step"], r"obs_labels\[0\] must be .*not 'episode' or 'step'"),
    ("action_space", {"kind": "multidiscrete"}, "action_space must be an object with kind 'discrete'"),
    ("action_space.n", 0, r"action_space.n must be an integer >= 1, got 0"),
    ("action_space.n", True, "action_space.n must be an integer"),
    ("action_space.names", ["a", "b"], "action_space.names must be empty or 3 names"),
    ("opponent_action_space.n", KeyError, r"opponent_action_space lacks field\(s\) \['n'\]"),
    ("episode_length", 0, "episode_length must be an integer >= 1 or null"),
    ("episode_length", 12.5, "episode_length must be an integer >= 1 or null"),
    ("learner", "sac", "learner must be 'dqn' or 'ppo'"),
    ("opponents", ["calm", "calm"], "opponents must be a list of unique"),
    ("opponents", "calm", "opponents must be a list"),
])
def test_malformed_specs_are_refused_naming_the_field(path, value, message):
    spec = {**BEACON, "colour": "red"} if path == "colour" else _with(path, value)
    with pytest.raises(SpecError, match=message):
        check_spec(spec)
    with pytest.raises(SpecError, match=message):
        description_from_spec(spec)


@pytest.mark.parametrize("space, message", [
    ({"kind": "box", "labels": ["f"], "low": 1.0, "high": -1.0}, "low < high"),
    ({"kind": "box", "labels": ["f", "g"], "low": [-1, 2], "high": 1}, "low < high for every label"),
    ({"kind": "box", "labels": ["f"], "low": [-1, -2], "high": 1}, "a list of 1 finite numbers"),
    ({"kind": "box", "labels": ["f"], "low": float("nan"), "high": 1}, "low must be a finite number"),
    ({"kind": "box", "labels": [], "low": -1, "high": 1}, "labels must be a list"),
])
def test_malformed_boxes_are_refused(space, message):
    spec = {**BEACON, "learner": "ppo", "action_space": space}
    with pytest.raises(SpecError, match=message):
        check_spec(spec)
    with pytest.raises(SpecError, match="'ppo' for continuous ego actions"):
        check_spec({**BEACON, "action_space": {"kind": "box", "labels": ["f"], "low": -1, "high": 1}})
    with pytest.raises(SpecError, match="must be a JSON object"):
        check_spec(["beacon"])


def test_the_env_spec_message_round_trips_and_bad_text_is_refused():
    msg = env_spec_message(BEACON)
    assert parse_env_spec(msg.data) == BEACON
    assert msg.data == env_spec_message(dict(reversed(list(BEACON.items())))).data  # sorted keys
    for bad in ("{", "[1, 2]", '{"name": "x"}'):
        with pytest.raises(ContractError, match="env_spec must hold a JSON object"):
            parse_env_spec(bad)
    with pytest.raises(ContractError, match="not JSON-able"):
        env_spec_message({"version": 1, "bad": object()})


# --- bags and checkpoints --------------------------------------------------------------------------

def test_old_bags_and_the_shipped_checkpoint_still_resolve_through_the_registry():
    found = read_spec(REPO / "bags" / "push_sampling")
    assert found.spec is None and found.env == "push" and found.namespaces == ("/mpr",)
    groups, failures = bag_specs([REPO / "bags"])
    assert not failures and len(groups) == 1 and len(groups[0].bags) == 2
    assert spec_identity(groups[0].spec) == spec_identity(spec_dict(env_spec("push")))
    assert checkpoint_spec(load_checkpoint(SHIPPED_CHECKPOINT)[1])["opponents"] == [
        "d=0.1", "d=0.3", "d=0.75", "d=1"]
    encoder, spec = load_encoder(SHIPPED_CHECKPOINT)
    assert spec["name"] == "push" and encoder.embedding_dim == 32


def test_a_checkpoint_loads_from_its_bytes_as_from_its_file_and_only_as_safetensors(tmp_path):
    """What a robot away from the trainer's disk loads (checkpoint_data): the same tensors, metadata and
    checks as from the file; bytes of anything else (a pickle, a cut file, another format) are refused."""
    import pickle

    from safetensors.torch import save_file
    data = SHIPPED_CHECKPOINT.read_bytes()
    tensors, metadata = load_checkpoint(SHIPPED_CHECKPOINT)
    got_tensors, got_metadata = load_checkpoint_bytes(data, "/elsewhere/phi.safetensors")
    assert got_metadata == metadata and got_tensors.keys() == tensors.keys()
    assert all(torch.equal(got_tensors[k], tensors[k]) for k in tensors)
    by_path, _ = load_learner(SHIPPED_CHECKPOINT, "push")
    by_bytes, _ = load_learner("/elsewhere/phi.safetensors", "push", data)
    assert all(torch.equal(a, b)
               for a, b in zip(by_path.state_dict().values(), by_bytes.state_dict().values()))
    encoder, spec = load_encoder("/elsewhere/phi.safetensors", data=data)
    assert spec["name"] == "push" and encoder.embedding_dim == 32
    other = tmp_path / "other_format.safetensors"
    save_file({"x": torch.zeros(2)}, str(other), metadata={"format": "someone_else/1"})
    for bad, match in ((pickle.dumps({"x": 1}), "not a readable safetensors"),
                       (data[: len(data) // 2], "not a readable safetensors"), (b"", "not a readable"),
                       (other.read_bytes(), "has format 'someone_else/1'")):
        with pytest.raises(CheckpointError, match=match):
            load_checkpoint_bytes(bad, "/elsewhere/phi.safetensors")


@pytest.fixture(scope="module")
def beacon_bag(tmp_path_factory):
    return write_bag(tmp_path_factory.mktemp("beacon") / "beacon_bag", beacon_episodes(16, seed=1), BEACON,
                     "beacon")


def test_a_bag_carries_its_spec_and_the_trainer_fits_it_with_no_env(tmp_path, beacon_bag):
    torch.set_num_threads(1)
    assert read_spec(beacon_bag).spec == BEACON
    bag = read_bag(beacon_bag, env="beacon", obs_labels=BEACON["obs_labels"])
    assert bag.spec == BEACON and bag.env == "beacon" and len(bag.episodes) == 48
    out = tmp_path / "phi.safetensors"
    lines = []
    report = fit_from_bags([beacon_bag], out, SMALL, log=lines.append)  # no env, no start
    assert report["env"] == "beacon" and report["representation_only"]
    assert report["opponents"] == ["calm", "pusher", "wild"]  # 'train': the bags' run opponents
    assert any("known from the bags only" in line for line in lines)
    tensors, metadata = load_checkpoint(out)
    assert metadata["spec"] == BEACON and metadata["representation_only"] is True
    assert all(k.startswith("phi.") for k in tensors)
    # encoder_node's loader needs the checkpoint only; agent_node's refuses it with the reason
    encoder, spec = load_encoder(out)
    assert spec == BEACON and encoder.labels == ["calm", "pusher", "wild"] and encoder.embedding_dim == 8
    z = [encoder.step(o) for o in beacon_episodes(1, seed=9, labels=("pusher",))[0].obs]
    assert encoder.nearest(z[-1]).opponent in BEACON["opponents"]
    with pytest.raises(CheckpointError, match="representation-only checkpoint: no policy"):
        load_learner(out, "push")
    assert "representation-only checkpoint: no policy" in REPRESENTATION_ONLY
    with pytest.raises(CheckpointError, match=r"of env spec 'beacon' .* not of env 'push'"):
        load_encoder(out, "push")


def test_two_specs_in_a_folder_are_each_named_and_one_is_chosen(tmp_path, beacon_bag):
    folder = tmp_path / "bags"
    folder.mkdir()
    other = {**BEACON, "obs_labels": ["beacon_dx", "beacon_dy", "push_seen"]}  # same name, other labels
    write_bag(folder / "beacon_a", beacon_episodes(4, seed=2), BEACON, "beacon")
    write_bag(folder / "beacon_b", beacon_episodes(4, seed=3), other, "beacon")
    write_bag(folder / "old_push", [], None, "push")  # no spec, no topics: nothing says what it holds
    with pytest.raises(ValueError) as err:
        fit_from_bags([folder, REPO / "bags" / "push_test"], tmp_path / "x.safetensors", SMALL,
                      log=lambda line: None)
    text = str(err.value)
    assert "the bags hold 3 env specs" in text and "--spec NAME" in text
    assert "'beacon' (obs beacon_dx, beacon_dy, last_push; ego Discrete(3), opponent Discrete(4); dqn)" \
        in text and "push_seen" in text and "'push' (obs target_dx" in text
    assert "beacon_a" in text and "beacon_b" in text and "push_test" in text
    with pytest.raises(ValueError, match="several specs are named 'beacon'"):
        fit_from_bags([folder], tmp_path / "x.safetensors", SMALL, spec_name="beacon", log=lambda line: None)
    lines = []
    report = fit_from_bags([folder, REPO / "bags" / "push_sampling"], tmp_path / "x.safetensors",
                           dataclasses.replace(SMALL, epochs=1), spec_name="push", log=lines.append)
    assert report["env"] == "push" and [b["path"] for b in report["bags"]] == [
        str(REPO / "bags" / "push_sampling")]
    skipped = {Path(s["path"]).name: s["problem"] for s in report["skipped"]}
    assert set(skipped) == {"beacon_a", "beacon_b", "old_push"}
    assert "of env spec 'beacon'" in skipped["beacon_a"]
    assert "no namespace holds the mpr_ros topics" in skipped["old_push"]


def test_a_start_checkpoint_of_another_spec_is_refused_naming_both(tmp_path, beacon_bag):
    with pytest.raises(ValueError) as err:
        fit_from_bags([beacon_bag], tmp_path / "x.safetensors", SMALL, start=SHIPPED_CHECKPOINT,
                      log=lambda line: None)
    assert "the starting checkpoint is of env spec 'push' (obs target_dx" in str(err.value)
    assert "the bags are of 'beacon' (obs beacon_dx" in str(err.value)
    assert not (tmp_path / "x.safetensors").exists()


def test_cli_reads_the_spec_from_old_bags_and_writes_representation_only(tmp_path, capsys):
    torch.set_num_threads(1)
    out = tmp_path / "phi.safetensors"
    rc = offline_main(["--bags", str(REPO / "bags" / "push_test"), str(REPO / "bags" / "push_sampling"),
                       "--output", str(out), "--epochs", "1", "--representation-only"])
    assert rc == 0, capsys.readouterr().err
    tensors, metadata = load_checkpoint(out)
    assert metadata["env"] == "push" and metadata["representation_only"] is True
    assert metadata["spec"]["name"] == "push" and not any(k.startswith("q.") for k in tensors)
    assert metadata["dqn"] == load_checkpoint(SHIPPED_CHECKPOINT)[1]["dqn"]  # phi from the shipped start
    assert load_encoder(out, "push")[1]["opponents"] == ["d=0.1", "d=0.3", "d=0.75", "d=1"]
    rc = offline_main(["--bags", str(REPO / "bags" / "push_test"), "--output", str(tmp_path / "y"),
                       "--spec", "keep"])
    assert rc == 1 and "no bag holds env 'keep'" in capsys.readouterr().err
