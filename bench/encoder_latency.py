"""phi per-step latency: one LSTM step with carried state (PhiStepper, what encoder_node does) against
re-encoding the whole history with torch, at history length T (default 150). Goal: >= 10x at p50.

With ``--spec``: encoder_node's per-step work (unpack the observation, one phi step, pack the
representation, the nearest-opponent reading) at step T on a representation-only checkpoint of an env
mpr_ros does not register (the shipped Push phi under another name and labels, loaded by policy.load_encoder
from the checkpoint alone) against the shipped Push checkpoint loaded as before specs travelled
(load_learner + EpisodeEncoder). Both in one run, interleaved in rounds; goal: ratio <= 1.2 at p50.

Usage: python bench/encoder_latency.py [--T 150] [--repeats 300] [--out encoder_latency.csv]
       python bench/encoder_latency.py --spec [--T 150] [--out results/bench_spec_encoder.csv]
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


def spec_only_checkpoint(path: Path) -> Path:
    """The shipped Push phi as a representation-only checkpoint of an unregistered env 'robot_push'."""
    from mpr_ros.checkpoint import load_checkpoint, save_checkpoint
    from mpr_ros.envs import env_spec, spec_dict
    from mpr_ros.policy import SHIPPED_CHECKPOINT

    tensors, metadata = load_checkpoint(SHIPPED_CHECKPOINT)
    labels = [f"odom_{i}" for i in range(OBS_DIM)]
    spec = {**spec_dict(env_spec("push"), metadata["opponents"]), "name": "robot_push",
            "obs_labels": labels}
    keep = ("method", "seed", "dqn", "opponents", "d2", "reference_representations")
    save_checkpoint(path, {k: v for k, v in tensors.items() if k.startswith("phi.")},
                    {**{k: metadata[k] for k in keep}, "env": "robot_push", "obs_labels": labels,
                     "spec": spec, "representation_only": True})
    return path


@torch.no_grad()
def measure_spec(T: int, repeats: int, seed: int, rounds: int = 10) -> dict:
    """encoder_node's per-step work at step T: spec-only checkpoint (A) against the Push one (B)."""
    import tempfile

    from msg_bridge.contract import nearest_opponent_status, pack_step, unpack_step
    from mpr_ros.envs import env_spec
    from mpr_ros.policy import SHIPPED_CHECKPOINT, EpisodeEncoder, load_encoder, load_learner

    with tempfile.TemporaryDirectory() as tmp:
        spec_enc, spec = load_encoder(spec_only_checkpoint(Path(tmp) / "robot_push.safetensors"))
    learner, metadata = load_learner(SHIPPED_CHECKPOINT, "push")
    push_enc = EpisodeEncoder(learner, metadata)
    rng = np.random.default_rng(seed)
    history = rng.normal(size=(T, OBS_DIM))
    setups = {}
    for name, encoder, labels in (("spec_only", spec_enc, tuple(spec["obs_labels"])),
                                  ("push", push_enc, env_spec("push").obs_labels)):
        encoder.reset()
        for t in range(T - 1):
            encoder.step(history[t])
        z_labels = tuple(f"z_{i}" for i in range(encoder.embedding_dim))
        setups[name] = (encoder, encoder.state, labels, z_labels, pack_step(0, T - 1, labels, history[-1]))

    def node_step(encoder, state, labels, z_labels, msg):
        encoder.state = state
        step = unpack_step(msg, labels)
        z = encoder.step(step.values)
        pack_step(step.episode, step.step, z_labels, z)
        reading = encoder.nearest(z)
        nearest_opponent_status(step.episode, step.step, reading.opponent, reading.distance, reading.novel)
        return z

    z_a, z_b = node_step(*setups["spec_only"]), node_step(*setups["push"])
    assert np.allclose(z_a, z_b), "the same phi gave different representations"
    times = {name: [] for name in setups}
    per_round = max(1, repeats // rounds)
    for _ in range(rounds):  # interleaved, so that a drift of the machine's speed hits both alike
        for name, args in setups.items():
            for _ in range(20):
                node_step(*args)
            for _ in range(per_round):
                t0 = time.perf_counter()
                node_step(*args)
                times[name].append(time.perf_counter() - t0)
    a, b = (np.asarray(times[n]) * 1e6 for n in ("spec_only", "push"))
    return {"T": T, "repeats": len(a), "spec_only_p50_us": float(np.percentile(a, 50)),
            "spec_only_p99_us": float(np.percentile(a, 99)), "push_p50_us": float(np.percentile(b, 50)),
            "push_p99_us": float(np.percentile(b, 99)),
            "ratio_p50": float(np.percentile(a, 50) / np.percentile(b, 50))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--T", type=int, default=150, help="history length (default 150)")
    p.add_argument("--repeats", type=int, default=1000)
    p.add_argument("--threads", type=int, default=1, help="torch threads (encoder_node uses the default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, help="append the figures to this CSV")
    p.add_argument("--spec", action="store_true",
                   help="encoder_node's step on a spec-only checkpoint against the Push checkpoint")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.spec:
        r = measure_spec(args.T, args.repeats, args.seed)
        print(f"encoder_node's per-step work at T = {r['T']} ({platform.processor() or platform.machine()}, "
              f"torch {torch.__version__}, {args.threads} thread(s), {r['repeats']} steps each, interleaved)")
        print(f"  representation-only, unregistered spec: p50 {r['spec_only_p50_us']:8.1f} us, "
              f"p99 {r['spec_only_p99_us']:8.1f} us")
        print(f"  shipped Push checkpoint (load_learner): p50 {r['push_p50_us']:8.1f} us, "
              f"p99 {r['push_p99_us']:8.1f} us")
        print(f"  ratio at p50: {r['ratio_p50']:.3f} (goal <= 1.2)")
        if args.out:
            append_rows(args.out, [{**r, "command": "python bench/encoder_latency.py --spec " + " ".join(
                f"--{k} {v}" for k, v in (("T", args.T), ("repeats", args.repeats)))}])
        return 0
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
