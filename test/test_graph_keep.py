"""The graph runs Keep: continuous forces through the same topic contract, and the same returns as the
in-process evaluation of the same PPO checkpoint and seed (lockstep: exact)."""
import numpy as np
import torch

from mpr_ros.envs import keep
from mpr_ros.learners.ppo import PPOConfig
from mpr_ros.policy import load_learner
from mpr_ros.simulation import Simulation, evaluate_in_process
from mpr_ros.study import StudyConfig, train_run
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
    listener, diag, _ = run_graph(tmp_path, 2, ns="/keep", episodes=EPISODES,
                                  bridge=["-p", "env:=keep", "-p", "opponents:=test", "-p", "seed:=4"],
                                  encoder=keep_args, agent=keep_args)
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
