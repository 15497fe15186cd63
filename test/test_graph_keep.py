"""The graph runs Keep: continuous forces through the same topic contract, and the same returns as the
in-process evaluation of the same PPO checkpoint and seed (lockstep: exact); bad forces are dropped and
counted while the graph goes on."""
import numpy as np
import torch

from std_msgs.msg import Float64MultiArray

from msg_bridge.contract import pack_step
from msg_bridge.qos import EVENT_QOS
from mpr_ros.envs import keep
from mpr_ros.learners.ppo import PPOConfig
from mpr_ros.policy import load_learner
from mpr_ros.simulation import Simulation, evaluate_in_process
from mpr_ros.studies.config import StudyConfig
from mpr_ros.studies.keep import train_run
from test_graph import run_graph

EPISODES = 3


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
