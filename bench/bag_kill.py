"""What a SIGKILL of a bag's writer costs: at most the chunk it had not flushed, in messages and seconds.

A writer process (msg_bridge.bag.BagWriter at the recorder's chunk settings: ``DEFAULT_CHUNK_SIZE`` bytes or
``DEFAULT_FLUSH_INTERVAL`` seconds, zstd) writes the messages of bags/push_test (every topic of the graph),
over and over, at ``--rate`` steps per second (each step brings the bag's messages per step, about 7.4), with
log_time = the wall clock at the write; it counts each message written in shared memory. At a random time
(uniform in ``--min-s`` .. ``--max-s``) the parent SIGKILLs it, then runs ``mpr_bag reindex`` on the bag
and counts what the repaired copy holds, and reads metadata.yaml as the killed writer left it.

Per kill: written (messages the writer took), flushed (metadata.yaml's count), recovered (the reindexed
copy's), lost = written - recovered, lost_s = the kill's time - the log_time of the first message lost (the
age of the chunk that died: everything older was safe; 0 when nothing was lost). The rows go to ``--out``;
the printout ends with the maxima.

Usage: python bench/bag_kill.py [--kills 20] [--rate 1000] [--out results/bench_bag_kill.csv]
"""
import argparse
import ctypes
import multiprocessing
import os
import random
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

from results_csv import append_rows  # bench/, this script's folder

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SOURCE = REPO / "bags" / "push_test"


def source_messages():
    """(topic, type, QoS, serialized bytes) of bags/push_test in file order, and its messages per step."""
    from msg_bridge.bag import BagReader
    from msg_bridge.qos import topic_qos

    reader = BagReader(SOURCE)
    msgs = [(m.topic, m.type, topic_qos(m.topic), m.data) for m in reader.messages()]
    steps = reader.topics["/mpr/joint_action"].message_count
    return msgs, len(msgs) / steps


def write_until_killed(bag: str, rate: float, written, log_times) -> None:
    """The writer process: paced writes until SIGKILL; ``written`` and ``log_times`` say how far it got."""
    from msg_bridge.bag import BagWriter

    msgs, per_step = source_messages()
    interval = 1.0 / (rate * per_step)
    writer = BagWriter(bag)  # the recorder's defaults: chunk size, flush interval, zstd
    channels = {}
    start = time.monotonic()
    i = 0
    while True:
        due = start + i * interval
        ahead = due - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
        topic, type_name, qos, data = msgs[i % len(msgs)]
        ch = channels.get(topic)
        if ch is None:
            ch = channels[topic] = writer.add_topic(topic, type_name, [qos])
        now = time.time_ns()
        log_times[i] = now
        i += 1
        written.value = i  # before the write: a kill inside it counts that message as lost
        writer.write(ch, data, now, now)


def one_kill(tmp: Path, trial: int, rate: float, after_s: float) -> dict:
    from msg_bridge.bag import BagReader
    from msg_bridge.bag.cli import reindex
    from msg_bridge.bag.metadata import read_metadata

    bag = tmp / f"kill_{trial}"
    ctx = multiprocessing.get_context("spawn")
    written = ctx.Value(ctypes.c_longlong, 0, lock=False)
    log_times = ctx.Array(ctypes.c_longlong, int(10 * (after_s + 10) * rate), lock=False)
    proc = ctx.Process(target=write_until_killed, args=(str(bag), rate, written, log_times))
    proc.start()
    while written.value == 0:  # start-up (imports) is not recording time
        time.sleep(0.01)
    time.sleep(after_s)
    os.kill(proc.pid, signal.SIGKILL)
    kill_ns = time.time_ns()
    proc.join()
    flushed = read_metadata(bag)["message_count"]
    out, _ = reindex(bag)
    recovered = [m.log_time for m in BagReader(out).messages()]
    n, kept = written.value, len(recovered)
    assert recovered == list(log_times[:kept]), "the recovered messages are the first ones written"
    return {"trial": trial, "rate_steps_s": rate, "killed_after_s": round(after_s, 3),
            "written": n, "flushed": flushed, "recovered": kept, "lost": n - kept,
            "lost_s": round((kill_ns - log_times[kept]) / 1e9, 3) if kept < n else 0.0,
            "bag_bytes": sum(f.stat().st_size for f in bag.glob("*.mcap"))}


def main(argv=None) -> int:
    from msg_bridge.bag.writer import DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_INTERVAL

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kills", type=int, default=20)
    p.add_argument("--rate", type=float, default=1000.0,
                   help="steps per second (default: about the lockstep graph's, docs/benchmarks.md)")
    p.add_argument("--min-s", type=float, default=1.0)
    p.add_argument("--max-s", type=float, default=5.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, help="append the rows to this CSV")
    args = p.parse_args(argv)
    rng = random.Random(args.seed)
    tmp = Path(tempfile.mkdtemp(prefix="bag_kill_"))
    rows = []
    try:
        for trial in range(args.kills):
            row = one_kill(tmp, trial, args.rate, rng.uniform(args.min_s, args.max_s))
            row.update(chunk_size=DEFAULT_CHUNK_SIZE, flush_interval_s=DEFAULT_FLUSH_INTERVAL)
            rows.append(row)
            print(", ".join(f"{k}={v}" for k, v in row.items()), flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if args.out:
        append_rows(args.out, rows)
    assert all(r["recovered"] <= r["written"] and r["flushed"] <= r["recovered"] for r in rows), rows
    print(f"{args.kills} kills at {args.rate:g} steps/s: lost at most {max(r['lost'] for r in rows)} "
          f"messages, the last {max(r['lost_s'] for r in rows):.3f} s before the kill (chunks of "
          f"{DEFAULT_CHUNK_SIZE} bytes or {DEFAULT_FLUSH_INTERVAL} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
