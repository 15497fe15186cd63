"""graph_monitor: the launcher's listener. Prints per-episode returns and the nearest-known-opponent readout.

Subscribes (relative names): episode (DiagnosticStatus), nearest_opponent (DiagnosticStatus). For each
episode it prints, once the episode has ended and the encoder's reading of its final observation is in (or
after ``grace_s``), one line:

    episode 3 vs d=0.5: return -12.345, nearest known opponent d=0.3 (7/10 of the last 10 steps,
    distance 0.012)

The readout is the majority of the last ``window`` readings (message field: a training label or "unknown").
Used in-process by the launcher (mpr_ros.nodes.launch); also runnable alone:
python -m mpr_ros.nodes.graph_monitor.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from diagnostic_msgs.msg import DiagnosticStatus

from msg_bridge.contract import EPISODE_END, parse_episode_event, parse_nearest_opponent
from msg_bridge.errors import ContractError
from msg_bridge.qos import EVENT_QOS, STEP_QOS
from mpr_ros.nodes.common import CountedNode, run
from mpr_ros.policy import majority


@dataclass
class EpisodeSummary:
    episode: int
    opponent: str
    ret: float
    steps: int
    status: str
    readout: str | None = None
    """Majority nearest-known-opponent readout over the window, None when the encoder sent none."""
    votes: int = 0
    window: int = 0
    distance: float | None = None
    readings: dict = field(default_factory=dict, repr=False)

    def line(self) -> str:
        text = f"episode {self.episode} vs {self.opponent}: return {self.ret:.3f}"
        if self.status != "complete":
            text += f" ({self.status} after {self.steps} steps)"
        if self.readout is None:
            return text + ", no nearest-opponent readings"
        return (f"{text}, nearest known opponent {self.readout} ({self.votes}/{self.window} of the last "
                f"{self.window} steps, distance {self.distance:.4g})")


class GraphMonitor(CountedNode):

    def __init__(self, printer=print, window: int = 10, grace_s: float = 1.0, **kwargs):
        super().__init__("graph_monitor", **kwargs)
        self.printer = printer
        self.window = window
        self.grace_s = grace_s
        self.readings: dict[int, dict[int, tuple[str, float]]] = {}
        self.ended: dict[int, tuple[float, EpisodeSummary]] = {}
        self.summaries: list[EpisodeSummary] = []
        self.create_subscription(DiagnosticStatus, "episode", self.on_episode, EVENT_QOS)
        self.nearest_sub = self.create_subscription(DiagnosticStatus, "nearest_opponent", self.on_nearest,
                                                    STEP_QOS)
        self.create_timer(0.1, self.flush)

    def on_episode(self, msg: DiagnosticStatus) -> None:
        try:
            ev = parse_episode_event(msg)
        except ContractError as err:
            self.reject(err.reason, f"episode event: {err}")
            return
        if ev["kind"] == EPISODE_END and ev["episode"] not in self.ended:
            s = EpisodeSummary(ev["episode"], ev["opponent"], ev["return"], ev["steps"], ev["status"])
            self.ended[ev["episode"]] = (time.monotonic(), s)
            self.flush()

    def on_nearest(self, msg: DiagnosticStatus) -> None:
        try:
            r = parse_nearest_opponent(msg)
        except ContractError as err:
            self.reject(err.reason, f"nearest_opponent: {err}")
            return
        self.readings.setdefault(r.episode, {})[r.step] = (r.readout, r.distance)
        if r.episode in self.ended:
            self.flush()

    def flush(self, force: bool = False) -> None:
        now = time.monotonic()
        for e in sorted(self.ended):
            t_end, s = self.ended[e]
            readings = self.readings.get(e, {})
            if not (force or s.steps in readings or now - t_end > self.grace_s):
                continue
            del self.ended[e]
            s.readings = self.readings.pop(e, {})
            s.readout, s.votes, s.window, s.distance = majority(s.readings, s.steps, self.window)
            self.summaries.append(s)
            self.counters["episodes_reported"] += 1
            self.printer(s.line())

    def pending(self) -> int:
        return len(self.ended)


def main(args=None) -> int:
    return run(GraphMonitor, args)


if __name__ == "__main__":
    raise SystemExit(main())
