"""The graph runs Keep: continuous forces through the same topic contract, and the same returns as the
in-process evaluation of the same PPO checkpoint and seed (lockstep: exact); bad forces are dropped and
counted while the graph goes on."""
import re
import subprocess
import time

import numpy as np
import torch

from std_msgs.msg import Float64MultiArray

from conftest import REPO, graph_env, start_node, stop_all
from msg_bridge.contract import pack_step
from msg_bridge.qos import EVENT_QOS
from mpr_ros.envs import keep
from mpr_ros.envs.builtin import SHIPPED_KEEP_CHECKPOINT
from mpr_ros.learners.ppo import PPOConfig
from mpr_ros.policy import load_learner
from mpr_ros.simulation import Simulation, evaluate_in_process
from mpr_ros.studies.config import StudyConfig
from mpr_ros.studies.keep import train_run
from test_graph import run_graph

EPISODES = 3
DEMO_DOMAIN = 228  # the demo's own (run_graph draws from test_graph's range)


def test_graph_runs_keep_and_agrees_with_in_process_evaluation(tmp_path):
    cfg = StudyConfig.for_env("keep", methods=("ppo+mpr-nors",), seeds=(0,), total_steps=3200, num_envs=16,
                              test_every=1600, test_episodes=4, num_sample=4, mds_episodes=2,
                              num_projections=10,
                              ppo=PPOConfig(update_iterations=2, minibatch_size=64, encoder_updates=2))
    train_run(cfg, "ppo+mpr-nors", 0, tmp_path / "study")
    ckpt = tmp_path / "study" / "runs" / "ppo+mpr-nors" / "seed_0" / "checkpoint.safetensors"
    keep_args = ["-p", "env:=keep", "-p", f"checkpoint:={ckpt}"]

    def bad_actions(listener):
        """A force beyond the bound and one with three components, for the first step: dropped, counted
        (as out of range, wrong labels, or for a step that is no longer current), and the graph goes on."""
        pub = listener.node.create_publisher(Float64MultiArray, "action", EVENT_QOS)
        listener.spin_until(lambda: pub.get_subscription_count() >= 1, 10, "the bridge's action subscription")
        pub.publish(pack_step(0, 0, keep.ACTION_LABELS, [5.0, 0.0]))
        pub.publish(pack_step(0, 0, ("force_x", "force_y", "force_z"), [0.0, 0.0, 0.0]))
    listener, diag, _ = run_graph(tmp_path, 2, ns="/keep", episodes=EPISODES,
                                  bridge=["-p", "env:=keep", "-p", "opponents:=test", "-p", "seed:=4"],
                                  encoder=keep_args, agent=keep_args, during=bad_actions)
    ends = sorted(listener.ends, key=lambda e: e["episode"])
    assert [e["status"] for e in ends] == ["complete"] * EPISODES
    torch.set_num_threads(1)
    learner, _ = load_learner(ckpt, "keep")
    reference = evaluate_in_process(learner, Simulation("keep", "test", 4), EPISODES)
    assert [e["return"] for e in ends] == reference
    assert len({e["opponent"] for e in ends}) == EPISODES  # a new random test opponent every episode
    length = keep.KeepConfig().episode_length
    assert listener.obs == EPISODES * (length + 1)
    assert diag["encoder_node"]["observations_processed"] == EPISODES * (length + 1)
    assert diag["agent_node"]["actions_published"] == EPISODES * length
    assert diag["agent_node"]["rejected"] == 0 and diag["encoder_node"]["rejected"] == 0
    assert np.isfinite([e["return"] for e in ends]).all()
    bridge = listener.diag["/keep/simulator_bridge"][1]
    assert bridge["rejected"] == 2 and bridge["actions_accepted"] == EPISODES * length


def test_the_keep_demo_runs_the_shipped_checkpoint_and_agrees_with_in_process_evaluation():
    """``scripts/demo --env keep``: no checkpoint given, the one Keep ships with (mpr_ros/data/README.md);
    the monitor prints the returns of its in-process evaluation on the same seed, exactly."""
    proc = subprocess.run(["bash", str(REPO / "scripts" / "demo"), "--env", "keep", "--episodes", "2",
                           "--seed", "4", "--ns", "/keep_demo"], cwd=REPO, env=graph_env(DEMO_DOMAIN),
                          capture_output=True, text=True, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    assert f"checkpoint {SHIPPED_KEEP_CHECKPOINT}" in out, out[-3000:]
    printed = re.findall(r"\[monitor\] episode \d+ vs .+?: return (-?[\d.]+)", out)
    torch.set_num_threads(1)
    learner, _ = load_learner(SHIPPED_KEEP_CHECKPOINT, "keep")
    reference = evaluate_in_process(learner, Simulation("keep", "test", 4), 2)
    assert printed == [f"{r:.3f}" for r in reference], out[-3000:]  # the monitor prints 3 decimals


def test_nodes_without_a_checkpoint_load_the_one_their_env_ships(tmp_path):
    """``ros2 run mpr_ros encoder_node --ros-args -p env:=keep`` (and agent_node): Keep's shipped checkpoint,
    not Push's; an env that ships none stops the node with one configure error naming it, exit code 1."""
    started = {("encoder_node", "keep"): f"checkpoint {SHIPPED_KEEP_CHECKPOINT} (ppo+mpr-nors)",
               ("agent_node", "keep"): f"checkpoint {SHIPPED_KEEP_CHECKPOINT}, epsilon"}
    refused = ("encoder_node", "beacon")
    logs = {case: tmp_path / f"{case[0]}_{case[1]}.log" for case in [*started, refused]}
    procs = {}
    for (node, env), path in logs.items():
        with open(path, "w") as log:
            procs[node, env] = start_node(node, f"/defaults_{env}", ["-p", f"env:={env}"], DEMO_DOMAIN, log)
    try:
        assert procs[refused].wait(timeout=60) == 1, logs[refused].read_text()
        text = logs[refused].read_text()
        errors = [line for line in text.splitlines() if "[ERROR]" in line]
        assert len(errors) == 1 and "checkpoint is empty and env 'beacon' ships none" in errors[0], text
        deadline = time.monotonic() + 60
        while not all(want in logs[case].read_text() for case, want in started.items()):
            assert time.monotonic() < deadline and all(procs[c].poll() is None for c in started), \
                {c: logs[c].read_text()[-2000:] for c in started}
            time.sleep(0.2)
    finally:
        stop_all(procs.values())
