"""The one way the benches keep their figures (rows appended to a CSV, the header written with the first)
and what they note and set of the host."""
import csv
import os
import struct
from contextlib import contextmanager
from pathlib import Path


def append_rows(path: Path, rows: list[dict]) -> None:
    """Append rows (dicts with the same keys) to path, creating it and its folder with a header if new."""
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not path.exists()
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        if new:
            writer.writeheader()
        writer.writerows(rows)


def cpu_times() -> list[int]:
    """The machine's CPU time counters (Linux /proc/stat, all CPUs: user, nice, system, idle, iowait, irq,
    softirq, steal)."""
    with open("/proc/stat") as f:
        return [int(x) for x in f.readline().split()[1:9]]


def steal_percent(before: list[int], after: list[int]) -> float:
    """Of the CPU time between two cpu_times(), the share the hypervisor gave to other guests (steal), in %:
    on a shared host the figure that says how far a run's timings can be trusted."""
    spent = [b - a for a, b in zip(before, after)]
    return round(100.0 * spent[7] / max(sum(spent), 1), 1)


@contextmanager
def polling_idle(held: bool):
    """While held, the kernel keeps idle CPUs in states of 0 us exit latency (polling): a PM QoS request
    lasts as long as /dev/cpu_dma_latency stays open."""
    if not held:
        yield
        return
    try:
        fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
    except OSError as e:
        raise SystemExit(f"/dev/cpu_dma_latency: {e}: holding idle CPUs in polling idle needs root") from e
    try:
        os.write(fd, struct.pack("i", 0))
        yield
    finally:
        os.close(fd)
