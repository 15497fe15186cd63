"""Hand-off times of the lockstep's steps, for bench/graph_hops.py: where a step's time goes.

With ``MPR_TRACE=<folder>`` in a node's environment, the bridge, encoder_node and agent_node note, for each
step (episode, step), the CLOCK_MONOTONIC time at each hand-off (``POINTS``): one clock for every process of
one host, so the notes of three processes join into per-hop latencies. Each node writes
``<folder>/<node>-<pid>.csv`` (point, episode, step, ns) when it is destroyed. Without the variable ``stamp``
returns 0 and ``mark`` returns at once, so the nodes pay two calls a step and nothing else.
"""
from __future__ import annotations

import csv
import os
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ENV = "MPR_TRACE"
POINTS = {
    "simulator_bridge": ("obs_out", "action_in", "stepped"),
    "encoder_node": ("obs_in", "rep_out"),
    "agent_node": ("obs_in", "rep_in", "action_out"),
}
"""Each node's points: obs_out just before the observation's publish; *_in on entry to the callback (before
the message is read); rep_out / action_out just before the publish; stepped once the env has stepped."""
HOPS = (
    ("observation to encoder", ("simulator_bridge", "obs_out"), ("encoder_node", "obs_in")),
    ("encoder's work", ("encoder_node", "obs_in"), ("encoder_node", "rep_out")),
    ("representation to agent", ("encoder_node", "rep_out"), ("agent_node", "rep_in")),
    ("agent's work", ("agent_node", "rep_in"), ("agent_node", "action_out")),
    ("action to bridge", ("agent_node", "action_out"), ("simulator_bridge", "action_in")),
    ("env step", ("simulator_bridge", "action_in"), ("simulator_bridge", "stepped")),
    ("bridge to next observation", ("simulator_bridge", "stepped"), ("simulator_bridge", "obs_out", 1)),
    ("observation to agent (beside)", ("simulator_bridge", "obs_out"), ("agent_node", "obs_in")),
    ("whole step", ("simulator_bridge", "obs_out"), ("simulator_bridge", "obs_out", 1)),
)
"""(name, from, to) in the order a step runs: a point is (node, point) of the same step, or (node, point, 1)
of the next one. The critical path is the first seven, which sum to the whole step; the agent's copy of the
observation runs beside the first hops."""
CRITICAL_PATH = tuple(name for name, _, _ in HOPS[:7])


class Trace:
    """One node's notes; a no-op unless ``MPR_TRACE`` names a folder."""

    def __init__(self, node: str):
        folder = os.environ.get(ENV)
        self.path = Path(folder) / f"{node}-{os.getpid()}.csv" if folder else None
        self.enabled = self.path is not None
        self.points = POINTS.get(node, ())
        self.rows: list[tuple[str, int, int, int]] = []

    def stamp(self) -> int:
        """Now, in CLOCK_MONOTONIC ns, when tracing; else 0."""
        return time.monotonic_ns() if self.enabled else 0

    def mark(self, point: str, key: tuple[int, int], ns: int = 0) -> None:
        """Note ``point`` of step ``key`` at ``ns`` (a ``stamp()`` taken earlier) or now."""
        if self.enabled:
            self.rows.append((point, key[0], key[1], ns or time.monotonic_ns()))

    def write(self) -> None:
        """Write the notes (atomically: a reader never sees half a file)."""
        if not self.enabled:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        with open(tmp, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(("point", "episode", "step", "ns"))
            writer.writerows(self.rows)
        os.replace(tmp, self.path)


def read_notes(folder: Path) -> dict:
    """{(node, point): {(episode, step): ns}} from every node's notes in ``folder``."""
    notes = defaultdict(dict)
    for path in sorted(Path(folder).glob("*.csv")):
        node = path.stem.rsplit("-", 1)[0]
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                notes[(node, row["point"])][(int(row["episode"]), int(row["step"]))] = int(row["ns"])
    return notes


def hop_gaps(notes: dict, hop: tuple, first_episode: int = 0) -> dict:
    """{(episode, step): us} of one hop of HOPS, for each step of ``first_episode`` on noted at both ends."""
    _, start, end = hop
    first, last = notes.get(start[:2], {}), notes.get(end[:2], {})
    ahead = end[2] if len(end) == 3 else 0
    return {(e, t): (last[(e, t + ahead)] - ns) / 1e3 for (e, t), ns in first.items()
            if e >= first_episode and (e, t + ahead) in last}


def hop_table(notes: dict, first_episode: int = 0) -> list[dict]:
    """One row per hop of HOPS: p50, p99 and mean in us, and their number, over the whole steps (an episode's
    final observation, which no action answers, is left out)."""
    steps = set(hop_gaps(notes, HOPS[-1], first_episode))
    rows = []
    for hop in HOPS:
        gaps = np.array([us for key, us in hop_gaps(notes, hop, first_episode).items() if key in steps])
        if gaps.size == 0:
            raise ValueError(f"no step noted at both ends of hop {hop[0]!r}; notes of {sorted(notes)}")
        p50, p99 = np.percentile(gaps, [50, 99])
        rows.append({"hop": hop[0], "p50_us": round(float(p50), 1), "p99_us": round(float(p99), 1),
                     "mean_us": round(float(gaps.mean()), 1), "steps": int(gaps.size)})
    return rows
