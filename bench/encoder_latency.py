"""phi per-step latency: one LSTM step with carried state (PhiStepper, what encoder_node does) against
re-encoding the whole history with torch, at history length T (default 150). Goal: >= 10x at p50.

Usage: python bench/encoder_latency.py [--T 150] [--repeats 300] [--out encoder_latency.csv]
"""
import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from results_csv import append_rows  # bench/, this script's folder

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mpr_ros.encoder import Phi, PhiStepper  # noqa: E402
from mpr_ros.envs.push import OBS_DIM  # noqa: E402


@torch.no_grad()
def measure(T: int, repeats: int, seed: int) -> dict:
    torch.manual_seed(seed)
    phi = Phi(OBS_DIM).eval()
    stepper = PhiStepper(phi)
    history = torch.randn(1, T, OBS_DIM)
    # incremental: the step that receives observation T, with the state carried over T-1 steps
    _, state = phi(history[:, :-1])
    np_state = (state[0][:, 0].numpy().copy(), state[1][:, 0].numpy().copy())
    last = history[:, -1]
    last_np = last[0].numpy()
    z_np, _ = stepper.step(last_np, np_state)
    z_full, _ = phi(history)

    def timed(call) -> np.ndarray:
        """Microseconds per call over ``repeats`` calls, after a warm-up, each variant in its own loop."""
        for _ in range(20):
            call()
        times = np.empty(repeats)
        for i in range(repeats):
            t0 = time.perf_counter()
            call()
            times[i] = time.perf_counter() - t0
        return times * 1e6

    inc = timed(lambda: stepper.step(last_np, np_state))
    tst = timed(lambda: phi.step(last, state))
    ful = timed(lambda: phi(history))
    assert np.allclose(z_np, z_full[0, -1].numpy(), atol=1e-5), "incremental and full encodings differ"
    return {"T": T, "repeats": repeats,
            "incremental_p50_us": float(np.percentile(inc, 50)),
            "incremental_p99_us": float(np.percentile(inc, 99)),
            "torch_step_p50_us": float(np.percentile(tst, 50)),
            "torch_step_p99_us": float(np.percentile(tst, 99)),
            "full_p50_us": float(np.percentile(ful, 50)), "full_p99_us": float(np.percentile(ful, 99)),
            "speedup_p50": float(np.percentile(ful, 50) / np.percentile(inc, 50))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--T", type=int, default=150, help="history length (default 150)")
    p.add_argument("--repeats", type=int, default=1000)
    p.add_argument("--threads", type=int, default=1, help="torch threads (encoder_node uses the default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, help="append the figures to this CSV")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    r = measure(args.T, args.repeats, args.seed)
    print(f"phi at T = {r['T']} ({platform.processor() or platform.machine()}, torch {torch.__version__}, "
          f"{args.threads} thread(s), {r['repeats']} repeats)")
    print(f"  incremental (PhiStepper, as encoder_node):  p50 {r['incremental_p50_us']:8.1f} us, "
          f"p99 {r['incremental_p99_us']:8.1f} us")
    print(f"  incremental with torch (Phi.step):          p50 {r['torch_step_p50_us']:8.1f} us, "
          f"p99 {r['torch_step_p99_us']:8.1f} us")
    print(f"  re-encode the whole history:                p50 {r['full_p50_us']:8.1f} us, "
          f"p99 {r['full_p99_us']:8.1f} us")
    print(f"  speedup at p50: {r['speedup_p50']:.1f}x (goal >= 10x)")
    if args.out:
        append_rows(args.out, [r])
    return 0


if __name__ == "__main__":
    sys.exit(main())
