"""Online training of Keep's phi in the graph: mpr_graph --env keep --train.

The launcher runs bridge, encoder, agent and trainer against the 4 training pullers, from an untrained
PPO+MPR-NoRS Keep checkpoint (test_fit_keep.keep_study_checkpoint). Checks: the trainer refits on the live
episodes (continuous joint actions, sliced-Wasserstein d2) and writes a checkpoint that load_learner(path,
'keep') takes, whose phi differs from the start's and whose policy weights are the start's; the encoder
switches to it; the launcher stops every node on Ctrl-C with exit code 0.
"""
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch

from test_fit_keep import TRAIN_LABELS, keep_study_checkpoint
from conftest import gone, graph_env, started_pids

DOMAIN = 96
NS = "/t_train_keep"


def test_online_training_of_keep_switches_the_encoder_to_the_refitted_phi(tmp_path):
    start = keep_study_checkpoint(tmp_path / "start.safetensors")
    out_path = tmp_path / "train" / "phi.safetensors"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mpr_ros.nodes.launch", "--env", "keep", "--checkpoint", str(start),
         "--opponents", "train", "--episodes", "0", "--ns", NS, "--train", "--refit-every", "8", "--epochs",
         "2", "--train-output", str(out_path)],
        cwd=tmp_path, env=graph_env(DOMAIN), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    output = []
    reader = threading.Thread(target=lambda: output.extend(proc.stdout), daemon=True)
    reader.start()
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None and not re.search(
            r"\[encoder_node\].*now encoding with", "".join(output)):
        time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=60)
    reader.join(timeout=10)
    out = "".join(output)
    assert proc.returncode == 0, out
    assert all(gone(pid) for pid in started_pids(out).values())
    switched = re.findall(r"\[encoder_node\].*now encoding with (\S+)", out)
    written = sorted(out_path.parent.glob("phi_*.safetensors"))
    assert switched and written and all(Path(p) in written for p in switched), out

    from mpr_ros.checkpoint import load_checkpoint
    from mpr_ros.policy import load_learner
    t0, _ = load_checkpoint(start)
    t1, meta1 = load_checkpoint(written[0])
    assert any(not torch.equal(t0[k], t1[k]) for k in t0 if k.startswith("phi."))
    assert all(torch.equal(t0[k], t1[k]) for k in t0 if not k.startswith("phi."))
    assert 2 <= len(meta1["opponents"]) and set(meta1["opponents"]) <= set(TRAIN_LABELS)
    d2 = np.asarray(meta1["d2"])
    assert np.allclose(d2, d2.T) and np.all(np.diag(d2) == 0)
    learner, _ = load_learner(written[0], "keep")
    assert learner.phi is not None
