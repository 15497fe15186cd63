"""Where an MPR run's time goes, and what the ways to speed up phi's updates give on this CPU.

An MPR or DPIQN run on Push is almost all DQN.update, and the update is almost all phi's 2-layer LSTM (128
units) forward and backward over a batch of 64 episodes of 26 steps. Each way is timed against torch's own
training kernel (oneDNN) in the same process, alternating, on the same batch:
- ``onednn``: nn.LSTM as the learners call it (the reference);
- ``native``: nn.LSTM with oneDNN disabled (ATen's own per-step kernel);
- ``written``: the recurrence and its backward written out as an autograd Function, every weight gradient one
  matrix product over all steps (``WrittenLSTM`` below; values and gradients checked against nn.LSTM first);
- ``inference``: nn.LSTM's forward alone without autograd, the cheapest pass over the batch (a floor, not a
  way to train);
- the whole ``DQN.update`` of dqn, dqn+mpr-nors and dpiqn, with Adam's default (foreach) and ``fused=True``;
- with ``--compile``: the recurrence as plain torch ops, unrolled, through ``torch.compile`` (inductor's C++
  kernels; its compile time is reported apart).
``--threads 2`` shows what a run would gain from the second core, which a study's second worker already uses.

Usage: python bench/phi_update_time.py [--repeats 5] [--iters 20] [--threads 1]
       [--out results/bench_phi_update.csv]
"""
import argparse
import csv
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mpr_ros.buffer import EpisodeBatch, EpisodeBuffer  # noqa: E402
from mpr_ros.envs import push  # noqa: E402
from mpr_ros.learners.dqn import DQN  # noqa: E402
from mpr_ros.methods import get_method  # noqa: E402

BATCH, STEPS, HIDDEN = 64, push.PushConfig().episode_length + 1, 128


class _Layer(torch.autograd.Function):
    """One LSTM layer over x (T, B, I) from (h0, c0): outputs (T, B, H), torch's gate order and biases."""

    @staticmethod
    def forward(ctx, x, h0, c0, w_ih, w_hh, b_ih, b_hh):
        steps, batch, _ = x.shape
        n = w_hh.shape[1]
        gx = torch.addmm(b_ih + b_hh, x.reshape(steps * batch, -1), w_ih.t()).view(steps, batch, 4 * n)
        h, c = x.new_empty(steps + 1, batch, n), x.new_empty(steps + 1, batch, n)
        tanh_c, gates = x.new_empty(steps, batch, n), x.new_empty(steps, batch, 4 * n)
        h[0], c[0] = h0, c0
        w_hh_t = w_hh.t()
        for t in range(steps):
            g = torch.addmm(gx[t], h[t], w_hh_t)
            a = gates[t]
            torch.sigmoid(g, out=a)
            torch.tanh(g[:, 2 * n:3 * n], out=a[:, 2 * n:3 * n])
            torch.addcmul(a[:, n:2 * n] * c[t], a[:, :n], a[:, 2 * n:3 * n], out=c[t + 1])
            torch.tanh(c[t + 1], out=tanh_c[t])
            torch.mul(a[:, 3 * n:], tanh_c[t], out=h[t + 1])
        ctx.save_for_backward(x, w_ih, w_hh)
        ctx.intermediates = (h, c, tanh_c, gates)
        return h[1:]

    @staticmethod
    def backward(ctx, grad_out):
        x, w_ih, w_hh = ctx.saved_tensors
        h, c, tanh_c, gates = ctx.intermediates
        steps, batch, n = tanh_c.shape
        i, f, g, o = (gates[..., k * n:(k + 1) * n] for k in range(4))
        # what each step's gate gradients are, times dh or dc: all steps at once
        from_dh = tanh_c * o * (1 - o)
        into_dc = o * (1 - tanh_c * tanh_c)
        from_dc = torch.stack((g * i * (1 - i), c[:-1] * f * (1 - f), i * (1 - g * g)), dim=2)
        grad_gates = torch.empty_like(gates)
        dh = torch.zeros(batch, n)
        dc = torch.zeros(batch, n)
        for t in reversed(range(steps)):
            dh += grad_out[t]
            dc.addcmul_(dh, into_dc[t])
            dg = grad_gates[t]
            torch.mul(dc.unsqueeze(1), from_dc[t], out=dg[:, :3 * n].view(batch, 3, n))
            torch.mul(dh, from_dh[t], out=dg[:, 3 * n:])
            dc = dc * f[t]
            dh = dg @ w_hh
        flat = grad_gates.view(steps * batch, 4 * n)
        grad_b = flat.sum(0)
        return ((flat @ w_ih).view_as(x), dh, dc, flat.t() @ x.reshape(steps * batch, -1),
                flat.t() @ h[:-1].reshape(steps * batch, n), grad_b, grad_b)


def written_lstm(lstm: torch.nn.LSTM, x: torch.Tensor) -> torch.Tensor:
    """nn.LSTM's outputs (B, T, H) from a zero state, through _Layer."""
    out = x.transpose(0, 1).contiguous()
    zeros = x.new_zeros(x.shape[0], lstm.hidden_size)
    for k in range(lstm.num_layers):
        params = (getattr(lstm, f"{p}_l{k}") for p in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"))
        out = _Layer.apply(out, zeros, zeros, *params)
    return out.transpose(0, 1)


def unrolled_lstm(lstm: torch.nn.LSTM, x: torch.Tensor) -> torch.Tensor:
    """nn.LSTM's outputs (B, T, H) from a zero state as plain torch ops, step by step (what torch.compile
    fuses)."""
    out = x.transpose(0, 1)
    for k in range(lstm.num_layers):
        w_ih, w_hh = getattr(lstm, f"weight_ih_l{k}"), getattr(lstm, f"weight_hh_l{k}")
        bias = getattr(lstm, f"bias_ih_l{k}") + getattr(lstm, f"bias_hh_l{k}")
        gx = torch.nn.functional.linear(out, w_ih, bias)
        h = c = x.new_zeros(x.shape[0], lstm.hidden_size)
        steps = []
        for t in range(gx.shape[0]):
            i, f, g, o = (gx[t] + h @ w_hh.t()).chunk(4, dim=1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            steps.append(h)
        out = torch.stack(steps)
    return out.transpose(0, 1)


def check_written(lstm: torch.nn.LSTM, x: torch.Tensor) -> float:
    """Largest relative difference of written_lstm's outputs and weight gradients from nn.LSTM's."""
    weight = torch.randn(x.shape[0], x.shape[1], lstm.hidden_size)
    results = []
    for fn in (lambda: lstm(x)[0], lambda: written_lstm(lstm, x)):
        out = fn()
        results.append([out, *torch.autograd.grad((out * weight).sum(), list(lstm.parameters()))])
    torch_, written = ([t.detach() for t in r] for r in results)
    return max(float((a - b).abs().max() / b.abs().max()) for a, b in zip(torch_, written))


def per_call(fn, iters: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(iters):
        fn()
    return (time.perf_counter() - start) / iters


def filled_buffer(rng: np.random.Generator) -> EpisodeBuffer:
    n, horizon = 500, STEPS - 1
    buffer = EpisodeBuffer(2000, horizon, push.OBS_DIM)
    buffer.add(EpisodeBatch(rng.normal(size=(n, STEPS, push.OBS_DIM)).astype(np.float32),
                            rng.integers(0, push.NUM_ACTIONS, (n, horizon)),
                            rng.integers(0, push.NUM_ACTIONS, (n, horizon)),
                            rng.normal(size=(n, horizon)).astype(np.float32), rng.integers(0, 4, n)))
    return buffer


def update_ways(rng: np.random.Generator) -> dict:
    buffer = filled_buffer(rng)
    d2 = rng.random((4, 4))
    d2 = d2 + d2.T
    np.fill_diagonal(d2, 0)
    ways = {}
    for name in ("dqn", "dqn+mpr-nors", "dpiqn"):
        for fused in (False, True):
            learner = DQN(push.OBS_DIM, push.NUM_ACTIONS, push.NUM_ACTIONS, get_method(name))
            if fused:
                learner.q_optimizer = torch.optim.Adam(learner.q.parameters(), lr=1e-3, fused=True)
                if learner.phi is not None:
                    learner.phi_optimizer = torch.optim.Adam(learner.phi.parameters(), lr=1e-3, fused=True)
            ways[f"update {name}" + (" fused adam" if fused else "")] = \
                lambda ln=learner: ln.update(buffer, d2, rng)
    return ways


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="rounds over every way, alternating")
    parser.add_argument("--iters", type=int, default=20, help="calls per way per round")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (a study run uses 1)")
    parser.add_argument("--compile", action="store_true",
                        help="also time the unrolled LSTM under torch.compile")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", help="optional CSV file for the figures")
    args = parser.parse_args()
    if args.repeats < 1 or args.iters < 1 or args.threads < 1:
        parser.error("--repeats, --iters and --threads must be >= 1")
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    lstm = torch.nn.LSTM(push.OBS_DIM, HIDDEN, 2, batch_first=True)
    x = torch.as_tensor(rng.normal(size=(BATCH, STEPS, push.OBS_DIM)).astype(np.float32))
    print(f"written vs nn.LSTM, largest relative difference of outputs and gradients: "
          f"{check_written(lstm, x):.1e}")

    def train_step(forward):
        def step():
            forward().sum().backward()
        return step

    def native():
        with torch.backends.mkldnn.flags(enabled=False):
            lstm(x)[0].sum().backward()

    def inference():
        with torch.no_grad():
            lstm(x)

    ways = {"lstm onednn": train_step(lambda: lstm(x)[0]), "lstm native": native,
            "lstm written": train_step(lambda: written_lstm(lstm, x)), "lstm inference only": inference,
            **update_ways(rng)}
    compile_s = None
    if args.compile:
        compiled = torch.compile(unrolled_lstm)
        start = time.perf_counter()
        compiled(lstm, x).sum().backward()
        compile_s = round(time.perf_counter() - start, 1)
        print(f"torch.compile of the unrolled LSTM, forward and backward: {compile_s} s")
        ways["lstm compiled"] = train_step(lambda: compiled(lstm, x))
    times = {name: [] for name in ways}
    for _ in range(args.repeats):
        for name, fn in ways.items():
            times[name].append(per_call(fn, args.iters))
    reference = np.median(times["lstm onednn"])
    rows = []
    for name, t in times.items():
        ms = float(np.median(t)) * 1e3
        rows.append({"way": name, "ms_median": round(ms, 2), "ms_min": round(min(t) * 1e3, 2),
                     "vs_lstm_onednn": round(ms / (reference * 1e3), 3), "threads": args.threads,
                     "compile_s": compile_s if name == "lstm compiled" else "",
                     "torch": torch.__version__, "cpu": platform.processor() or platform.machine()})
        print(f"{name:>28}: {ms:7.2f} ms median ({rows[-1]['vs_lstm_onednn']:.2f}x the oneDNN LSTM step)")
    if args.out:
        with open(args.out, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)


if __name__ == "__main__":
    main()
