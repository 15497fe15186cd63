"""mpe2 simple_tag_v3 in the ROS 2 graph, real processes over DDS: simulator_bridge steps the PettingZoo env
(-p env:=pettingzoo), agent_node plays a scripted ego (-p policy:=...), a listener in this process checks what
arrives: observations with the env's labels, joint actions, episode start and end with the real steps, and
returns equal to an in-process run of the same seed. Discrete and continuous actions."""
import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray

from msg_bridge.contract import step_labels, unpack_step
from msg_bridge.qos import STEP_QOS
from mpr_ros.envs import tag_opponents as tag
from mpr_ros.checkpoint import load_checkpoint
from mpr_ros.envs.parallel import ParallelSetup, make_policy, register_parallel
from mpr_ros.policy import load_encoder
from mpr_ros.simulation import Simulation
from test_graph import FAST, Listener
from conftest import REPO, graph_env, start_node, stop_all

DOMAIN = 155  # 155..158: this module's graphs (test_graph draws 61..94, the recorder 1..60)
TAG = "mpe2.simple_tag_v3:parallel_env"
OPPONENTS = ",".join(tag.TRAIN + (tag.HELD_OUT,))
EPISODES = 4


def setup_args(kwargs: dict) -> list[str]:
    """The bridge's and the agent's env parameters; env_kwargs as pairs (a bare JSON object on the command
    line is a YAML mapping to rcl, refused), or JSON quoted as a YAML string."""
    if len(kwargs) == 1:
        text = ",".join(f"{k}={json.dumps(v)}" for k, v in kwargs.items())
    else:
        text = "'" + json.dumps(kwargs) + "'"
    return ["-p", "env:=pettingzoo", "-p", f"factory:={TAG}", "-p", f"env_kwargs:={text}",
            "-p", "ego:=agent_0", "-p", "opponent:=adversary_0"]


def in_process(kwargs: dict, seed: int, others: str, name: str):
    """(opponent, steps, return) per episode of the same seed, the scripted ego acting in process."""
    d = register_parallel(ParallelSetup(TAG, "agent_0", "adversary_0", json.dumps(kwargs), name=name))
    sim = Simulation(d.name, OPPONENTS, seed, config=others)
    out = []
    for _ in range(EPISODES):
        _, label, obs = sim.start_episode()
        ego = make_policy(tag.FleeEgo, 0, d.action_space)
        total, steps, done = 0.0, 0, False
        while not done:
            obs, _, reward, done = sim.step(ego(obs, None))
            total += reward
            steps += 1
        out.append((label, steps, total))
    return d, out


def run_tag_graph(tmp_path, kwargs: dict, seed: int, others: str, domain: int):
    log = open(tmp_path / "graph.log", "w")
    policy = "policy:=mpr_ros.envs.tag_opponents:FleeEgo"
    procs = [start_node("agent_node", "/tag", [*setup_args(kwargs), "-p", policy], domain, log)]
    listener = Listener("/tag", domain)
    joints, labels = [], set()
    listener.node.create_subscription(Float64MultiArray, "joint_action", joints.append, STEP_QOS)
    listener.node.create_subscription(Float64MultiArray, "observation",
                                      lambda m: labels.add(step_labels(m)), STEP_QOS)
    try:
        listener.spin_until(lambda: listener.node.count_publishers("/tag/action") >= 1, 90, "agent_node")
        bridge = start_node("simulator_bridge", "/tag",
                            [*setup_args(kwargs), "-p", f"opponents:={OPPONENTS}", "-p", f"others:={others}",
                             "-p", f"seed:={seed}", "-p", f"episodes:={EPISODES}", "-p", "min_subscribers:=2",
                             *FAST],
                            domain, log)
        procs.append(bridge)
        listener.spin_until(lambda: len(listener.ends) >= EPISODES or bridge.poll() is not None, 120,
                            "the episodes")
        assert bridge.wait(timeout=30) == 0, (tmp_path / "graph.log").read_text()
        listener.spin_until(lambda: len(listener.ends) >= EPISODES, 10, "episode_end events")
        diag = {n: listener.fresh_diag(f"/tag/{n}") for n in ("agent_node",)}
        diag["simulator_bridge"] = listener.diag["/tag/simulator_bridge"][1]
        return listener, joints, labels, diag
    finally:
        listener.close()
        stop_all(procs)
        log.close()


# discrete: every adversary chases and mpe2 ends the episode when the good agent is caught (seed 3: episodes
# 1 and 3 end early); continuous: the other adversaries circle
@pytest.mark.parametrize("kwargs,seed,others,offset", [
    ({"terminate_on_success": True}, 3, tag.TRAIN[0], 0),
    ({"continuous_actions": True, "max_cycles": 25}, 2, tag.OTHERS, 1)], ids=["discrete", "continuous"])
def test_simple_tag_in_the_graph_agrees_with_in_process(tmp_path, kwargs, seed, others, offset):
    d, reference = in_process(kwargs, seed, others, f"tag_graph_{offset}")
    listener, joints, labels, diag = run_tag_graph(tmp_path, kwargs, seed, others, DOMAIN + offset)
    starts = sorted(listener.starts, key=lambda e: e["episode"])
    ends = sorted(listener.ends, key=lambda e: e["episode"])
    assert [(e["opponent"], e["steps"], e["return"]) for e in ends] == reference  # exact: lockstep
    assert [e["status"] for e in ends] == ["complete"] * EPISODES
    assert {e["env"] for e in starts + ends} == {"simple_tag_v3"}
    assert [e["episode_length"] for e in starts] == [25] * EPISODES
    assert labels == {d.obs_labels} and len(d.obs_labels) == 14
    steps = sum(s for _, s, _ in reference)
    assert listener.obs == steps + EPISODES  # every observation o_0 .. o_T once
    assert len(joints) == steps
    joint = [unpack_step(m, d.joint_action_labels) for m in joints]
    values = np.stack([j.values for j in joint])
    if d.discrete:
        assert values.shape == (steps, 2) and np.all(values == np.round(values)) and values.max() <= 4
    else:
        assert values.shape == (steps, 10) and values.min() >= 0 and values.max() <= 1
    bridge = diag["simulator_bridge"]
    assert bridge["rejected"] == 0 and diag["agent_node"]["rejected"] == 0
    early = sum(s < 25 for _, s, _ in reference)
    if "terminate_on_success" in kwargs:
        assert early == 2 and reference[1][1] < 25  # the early end is exercised, not in the last episode
        assert bridge["actions_after_early_end"] >= 1
    assert bridge["actions_accepted"] == steps
    # the agent acts on the final observation of an episode the env ended early (it cannot know); the
    # bridge counts that action apart (the last one may come after its final diagnostics)
    assert diag["agent_node"]["actions_published"] == steps + early
    assert bridge.get("actions_after_early_end", 0) <= early


def test_the_nodes_refuse_a_bad_setup_at_start_in_one_line(tmp_path):
    """One [ERROR] line naming what was wrong and exit code 1, no traceback: an agent the env lacks, a
    factory that does not import, another agent without a policy, a space the contract cannot carry; and
    agent_node with a policy that does not import."""
    spaces = ["-p", "factory:=parallel_envs:make_env", "-p", "ego:=a", "-p", "opponent:=b",
              "-p", "others:=parallel_envs:first_action", "-p", "opponents:=parallel_envs:first_action"]
    cases = [(["-p", "ego:=agent_9"], "ego 'agent_9' is not an agent of simple_tag_v3; its agents: "
                                      "adversary_0, adversary_1, adversary_2, agent_0"),
             (["-p", "factory:=mpe2.no_env_v0:parallel_env"],
              "cannot import factory 'mpe2.no_env_v0:parallel_env'"),
             (["-p", f"others:=adversary_1={tag.OTHERS}"],
              "agent 'adversary_2' of simple_tag_v3 has no policy"),
             ([*spaces, "-p", "env_kwargs:=obs=dict"], "the observation space of agent 'a' is Dict")]
    env = graph_env(DOMAIN + 2)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "test"), env["PYTHONPATH"]])
    procs = []
    for override, _ in cases:
        args = [*setup_args({}), "-p", f"opponents:={tag.TRAIN[0]}", "-p", f"others:={tag.OTHERS}", *override]
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "mpr_ros.nodes.simulator_bridge", "--ros-args", *args], cwd=REPO, env=env,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    # and agent_node with a policy that does not import
    cases.append(([], "cannot import policy 'mpr_ros.envs.tag_opponents:Nobody'"))
    procs.append(subprocess.Popen(
        [sys.executable, "-m", "mpr_ros.nodes.agent_node", "--ros-args", *setup_args({}),
         "-p", "policy:=mpr_ros.envs.tag_opponents:Nobody"], cwd=REPO, env=env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True))
    for proc, (_, text) in zip(procs, cases):
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 1, out
        errors = [line for line in out.splitlines() if "[ERROR]" in line]
        assert len(errors) == 1 and text in errors[0], out
        assert "Traceback" not in out


def test_mpr_graph_runs_a_pettingzoo_env_with_a_scripted_ego(tmp_path):
    """mpr_graph --env pettingzoo passes the env's options to the bridge and agent_node; without a
    checkpoint for the env it runs no encoder; its returns are the in-process run's."""
    kwargs = {"continuous_actions": True}
    cmd = [sys.executable, "-m", "mpr_ros.nodes.launch", "--env", "pettingzoo", "--factory", TAG,
           "--env-kwargs", json.dumps(kwargs), "--ego", "agent_0", "--opponent", "adversary_0",
           "--opponents", OPPONENTS, "--others", tag.OTHERS, "--policy", "mpr_ros.envs.tag_opponents:FleeEgo",
           "--episodes", "2", "--seed", "5", "--ns", "/tag_launch"]
    out = subprocess.run(cmd, cwd=tmp_path, env=graph_env(DOMAIN + 2), capture_output=True, text=True,
                         timeout=180)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "started encoder_node" not in out.stdout
    lines = re.findall(r"\[monitor\] episode (\d) vs (\w+): return (-?[\d.]+)", out.stdout)
    _, reference = in_process(kwargs, 5, tag.OTHERS, "tag_launch")
    assert [(label, float(ret)) for _, label, ret in lines] == [
        (label, round(ret, 3)) for label, _, ret in reference[:2]]  # the monitor prints 3 decimals


def test_mpr_graph_trains_phi_online_on_a_pettingzoo_env(tmp_path):
    """mpr_graph --env pettingzoo --train: trainer_node, started with no env and no checkpoint, takes the
    spec from the bridge's env_spec topic and refits a fresh phi on the live episodes; the outputs are
    representation-only checkpoints of simple_tag_v3 that encoder_node's loader takes with no env code."""
    out_path = tmp_path / "phi.safetensors"
    cmd = [sys.executable, "-m", "mpr_ros.nodes.launch", "--env", "pettingzoo", "--factory", TAG,
           "--ego", "agent_0", "--opponent", "adversary_0", "--opponents", OPPONENTS, "--others", tag.OTHERS,
           "--policy", "mpr_ros.envs.tag_opponents:FleeEgo", "--episodes", "12", "--seed", "2",
           "--train", "--refit-every", "8", "--epochs", "2", "--train-output", str(out_path),
           "--ns", "/tag_train"]
    out = subprocess.run(cmd, cwd=tmp_path, env=graph_env(DOMAIN + 3), capture_output=True, text=True,
                         timeout=240)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "env spec from the env_spec topic: 'simple_tag_v3'" in out.stdout, out.stdout
    written = tmp_path / "phi_1.safetensors"
    assert written.is_file(), out.stdout
    _, metadata = load_checkpoint(written)
    assert metadata["representation_only"] is True
    assert metadata["spec"]["name"] == "simple_tag_v3"
    assert set(metadata["opponents"]) <= {path.split(":")[1] for path in OPPONENTS.split(",")}
    encoder, spec = load_encoder(written)
    assert spec["name"] == "simple_tag_v3"
    assert encoder.embedding_dim == len(metadata["reference_representations"][0])
