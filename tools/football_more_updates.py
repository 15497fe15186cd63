"""Ablation of the Football study: Keep's PPO update schedule instead of Appendix D's.

Appendix D makes 10 PPO updates of batch 64 (and 6 encoder updates of batch 10) per collection of 16
episodes; at the study's budget the goalkeeper's policy then stays close to uniform (README, "Results:
Football"). This runs PPO and PPO+MPR-NoRS, seed 0, with 80 updates of batch 1024 and 15 encoder updates of
batch 20 (Keep's, Appendix C), everything else as the football preset:

    python tools/football_more_updates.py          # writes results/football_more_updates/
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mpr_ros.envs.builtin import football_ppo_config  # noqa: E402
from mpr_ros.studies.config import StudyConfig  # noqa: E402
from mpr_ros.studies.football import train_run  # noqa: E402
from mpr_ros.studies.run import run_study  # noqa: E402

if __name__ == "__main__":
    ppo = football_ppo_config(update_iterations=80, minibatch_size=1024, encoder_updates=15,
                              encoder_batch_size=20)
    cfg = StudyConfig.for_env("football", methods=("ppo", "ppo+mpr-nors"), seeds=(0,), ppo=ppo)
    run_study(cfg, Path("results/football_more_updates"), train_run, workers=1, quiet=True)
