"""The topic contract as pure conversion functions: numpy/Python values <-> standard ROS 2 messages.

No rclpy node, no spinning: messages are plain data classes here, so every function is round-trip tested
without ``rclpy.init()`` (test/test_contract.py).

Per-step messages (observation, representation, action, joint_action, reward) are
``std_msgs/Float64MultiArray`` with ``data = [episode, step, v_0, ..., v_{n-1}]`` and one layout dimension
whose label is ``"episode,step,<label_0>,...,<label_{n-1}>"`` and whose size and stride are ``n + 2``.
float64 holds integer ids exactly up to 2**53.

Events (episode_start/episode_end, nearest_opponent) are ``diagnostic_msgs/DiagnosticStatus`` with
KeyValue values; floats are written with ``repr`` so they parse back bit for bit.
"""
from __future__ import annotations

import array
import functools
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout, String

from msg_bridge.errors import ContractError

ID_LABELS = ("episode", "step")
MAX_ID = 2 ** 53
EPISODE_START, EPISODE_END = "episode_start", "episode_end"
EVENT_KINDS = (EPISODE_START, EPISODE_END)
NEAREST_OPPONENT = "nearest_opponent"
UNKNOWN = "unknown"

TOPIC_TYPES = {
    "observation": "std_msgs/msg/Float64MultiArray", "representation": "std_msgs/msg/Float64MultiArray",
    "action": "std_msgs/msg/Float64MultiArray", "joint_action": "std_msgs/msg/Float64MultiArray",
    "reward": "std_msgs/msg/Float64MultiArray", "episode": "diagnostic_msgs/msg/DiagnosticStatus",
    "nearest_opponent": "diagnostic_msgs/msg/DiagnosticStatus", "checkpoint": "std_msgs/msg/String",
    "diagnostics": "diagnostic_msgs/msg/DiagnosticArray", "/clock": "rosgraph_msgs/msg/Clock",
}
"""Every topic of the graph (relative name, as the nodes create it) -> its message type (README table)."""


# --- per-step arrays ------------------------------------------------------------------------

@dataclass(frozen=True)
class StepData:
    """One per-step message, unpacked."""

    episode: int
    step: int
    labels: tuple[str, ...]
    values: np.ndarray = field(repr=False)
    """float64 (n,), read-only."""

    @property
    def key(self) -> tuple[int, int]:
        return (self.episode, self.step)


def _check_id(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value < MAX_ID:
        raise ContractError("bad_id", f"{name} must be an integer in [0, 2**53), got {value!r}")
    return int(value)


def _check_labels(labels: Sequence[str]) -> tuple[str, ...]:
    labels = tuple(labels)
    for label in labels:
        if not isinstance(label, str) or not label or "," in label or label != label.strip():
            raise ContractError("wrong_labels", f"labels must be non-empty strings without commas or "
                                                f"surrounding spaces, got {label!r}")
    if len(set(labels)) != len(labels) or set(labels) & set(ID_LABELS):
        raise ContractError("wrong_labels", f"labels must be unique and not 'episode'/'step', got {labels}")
    return labels


@functools.lru_cache(maxsize=64)
def _layout_label(labels: tuple[str, ...]) -> str:
    """The layout label for checked labels; a graph packs a handful of label sets every step, so the
    check and the join run once per set."""
    return ",".join(ID_LABELS + _check_labels(labels))


def pack_step(episode: int, step: int, labels: Sequence[str], values) -> Float64MultiArray:
    """Float64MultiArray for (episode, step) and the labelled values (finite, one per label)."""
    episode, step = _check_id("episode", episode), _check_id("step", step)
    labels = tuple(labels)
    label = _layout_label(labels)
    vals = np.asarray(values, dtype=np.float64).reshape(-1)
    if vals.shape[0] != len(labels):
        raise ContractError("wrong_length", f"{len(labels)} labels {labels} but {vals.shape[0]} values")
    if not np.isfinite(vals).all():
        raise ContractError("non_finite", f"values must be finite, got {vals.tolist()}")
    n = len(labels) + 2
    msg = Float64MultiArray()
    msg.layout = MultiArrayLayout(dim=[MultiArrayDimension(label=label, size=n, stride=n)], data_offset=0)
    data = array.array("d", (float(episode), float(step)))
    data.frombytes(vals.tobytes())
    msg.data = data
    return msg


@functools.lru_cache(maxsize=64)
def _split_label(label: str) -> tuple[str, ...] | None:
    """The value labels of a layout label, or None when it does not start with 'episode,step'."""
    parts = tuple(label.split(","))
    return parts[2:] if parts[:2] == ID_LABELS else None


def step_labels(msg: Float64MultiArray) -> tuple[str, ...]:
    """The value labels (without episode, step) a per-step message declares in its layout."""
    dims = msg.layout.dim
    if len(dims) != 1:
        raise ContractError("bad_layout", f"expected one layout dimension, got {len(dims)}")
    labels = _split_label(dims[0].label)
    if labels is None:
        raise ContractError("bad_layout", f"layout label must start with 'episode,step', got "
                                          f"{dims[0].label!r}")
    return labels


def _is_id(x: float) -> bool:
    return 0.0 <= x < MAX_ID and x == math.floor(x)  # False for NaN as well


def unpack_step(msg: Float64MultiArray, expected_labels: Sequence[str] | None = None) -> StepData:
    """Validate and unpack a per-step message. Raises ContractError naming what was expected."""
    labels = step_labels(msg)
    dim = msg.layout.dim[0]
    n = len(msg.data)
    if msg.layout.data_offset != 0:
        raise ContractError("bad_layout", f"data_offset must be 0, got {msg.layout.data_offset}")
    if expected_labels is not None:
        expected = tuple(expected_labels)
        if labels != expected:
            raise ContractError("wrong_labels", f"expected labels {expected}, got {labels}")
    if dim.size != len(labels) + 2 or dim.stride != dim.size:
        raise ContractError("bad_layout", f"layout size/stride {dim.size}/{dim.stride} do not match "
                                          f"{len(labels) + 2} labels")
    if n != len(labels) + 2:
        raise ContractError("wrong_length", f"expected {len(labels) + 2} values (episode, step, {labels}), "
                                            f"got {n}")
    episode, step = float(msg.data[0]), float(msg.data[1])
    if not (_is_id(episode) and _is_id(step)):
        raise ContractError("bad_id", f"episode and step must be integers in [0, 2**53), got "
                                      f"{[episode, step]}")
    values = np.array(msg.data[2:], dtype=np.float64)
    if not np.isfinite(values).all():
        raise ContractError("non_finite", f"values must be finite, got {values.tolist()}")
    values.setflags(write=False)
    return StepData(int(episode), int(step), labels, values)


# --- episode events -------------------------------------------------------------------------

def _kv(values: dict) -> list[KeyValue]:
    return [KeyValue(key=k, value=v) for k, v in values.items()]


def _values(msg: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in msg.values}


def _int(values: dict, key: str, where: str) -> int:
    try:
        text = values[key]
        out = int(text)
    except KeyError:
        raise ContractError("bad_event", f"{where}: missing value {key!r}") from None
    except ValueError:
        raise ContractError("bad_event", f"{where}: {key} must be an integer, got {text!r}") from None
    if not 0 <= out < MAX_ID:
        raise ContractError("bad_event", f"{where}: {key} must be in [0, 2**53), got {out}")
    return out


def _float(values: dict, key: str, where: str) -> float:
    try:
        text = values[key]
        out = float(text)
    except KeyError:
        raise ContractError("bad_event", f"{where}: missing value {key!r}") from None
    except ValueError:
        raise ContractError("bad_event", f"{where}: {key} must be a number, got {text!r}") from None
    return out


def episode_event(kind: str, episode: int, opponent: str, env: str, episode_length: int,
                  ret: float | None = None, steps: int | None = None,
                  status: str | None = None) -> DiagnosticStatus:
    """episode_start or episode_end as a DiagnosticStatus; the end carries return and steps.

    ``status`` (end only) is ``"complete"`` or ``"aborted"`` (the bridge gave up waiting for actions).
    """
    if kind not in EVENT_KINDS:
        raise ContractError("bad_event", f"kind must be one of {EVENT_KINDS}, got {kind!r}")
    episode, episode_length = _check_id("episode", episode), _check_id("episode_length", episode_length)
    values = {"episode": str(episode), "opponent": str(opponent), "env": str(env),
              "episode_length": str(episode_length)}
    level = DiagnosticStatus.OK
    if kind == EPISODE_END:
        if ret is None or steps is None or not math.isfinite(ret):
            raise ContractError("bad_event", f"episode_end needs a finite return and steps, got {ret!r}, "
                                             f"{steps!r}")
        status = status or "complete"
        if status not in ("complete", "aborted"):
            raise ContractError("bad_event", f"status must be 'complete' or 'aborted', got {status!r}")
        values.update({"return": repr(float(ret)), "steps": str(_check_id("steps", steps)), "status": status})
        level = DiagnosticStatus.OK if status == "complete" else DiagnosticStatus.WARN
        message = f"episode {episode} {status} vs {opponent}: return {float(ret):.3f} in {steps} steps"
    else:
        message = f"episode {episode} start vs {opponent}"
    return DiagnosticStatus(level=level, name=kind, message=message, hardware_id=str(env), values=_kv(values))


def parse_episode_event(msg: DiagnosticStatus) -> dict:
    """{kind, episode, opponent, env, episode_length[, return, steps, status]} from an episode event."""
    if msg.name not in EVENT_KINDS:
        raise ContractError("bad_event", f"episode event name must be one of {EVENT_KINDS}, got {msg.name!r}")
    values = _values(msg)
    where = msg.name
    out = {"kind": msg.name, "episode": _int(values, "episode", where),
           "episode_length": _int(values, "episode_length", where)}
    for key in ("opponent", "env"):
        if key not in values:
            raise ContractError("bad_event", f"{where}: missing value {key!r}")
        out[key] = values[key]
    if msg.name == EPISODE_END:
        out["return"] = _float(values, "return", where)
        out["steps"] = _int(values, "steps", where)
        out["status"] = values.get("status", "complete")
    return out


# --- nearest known opponent -----------------------------------------------------------------

@dataclass(frozen=True)
class NearestOpponent:
    """What a planner reads: the nearest training opponent and how far the representation is from it."""

    episode: int
    step: int
    opponent: str
    """Label of the nearest reference, e.g. 'd=0.3' (always a known label)."""
    distance: float
    """L2 distance from the representation to that reference."""
    novel: bool
    """distance > the encoder's novelty_threshold: 'nothing seen before'."""

    @property
    def readout(self) -> str:
        """The status message: the label, or 'unknown' when novel."""
        return UNKNOWN if self.novel else self.opponent


def nearest_opponent_status(episode: int, step: int, opponent: str, distance: float,
                            novel: bool) -> DiagnosticStatus:
    """DiagnosticStatus name='nearest_opponent', message=label or 'unknown'."""
    episode, step = _check_id("episode", episode), _check_id("step", step)
    if not math.isfinite(distance) or distance < 0:
        raise ContractError("non_finite", f"distance must be finite and >= 0, got {distance!r}")
    values = {"episode": str(episode), "step": str(step), "opponent": str(opponent),
              "distance": repr(float(distance)), "novel": "true" if novel else "false"}
    return DiagnosticStatus(level=DiagnosticStatus.OK, name=NEAREST_OPPONENT,
                            message=UNKNOWN if novel else str(opponent), values=_kv(values))


def parse_nearest_opponent(msg: DiagnosticStatus) -> NearestOpponent:
    if msg.name != NEAREST_OPPONENT:
        raise ContractError("bad_event", f"expected name {NEAREST_OPPONENT!r}, got {msg.name!r}")
    values = _values(msg)
    novel = values.get("novel")
    if novel not in ("true", "false"):
        raise ContractError("bad_event", f"nearest_opponent: novel must be 'true' or 'false', got {novel!r}")
    if "opponent" not in values:
        raise ContractError("bad_event", "nearest_opponent: missing value 'opponent'")
    return NearestOpponent(_int(values, "episode", NEAREST_OPPONENT), _int(values, "step", NEAREST_OPPONENT),
                           values["opponent"], _float(values, "distance", NEAREST_OPPONENT), novel == "true")


# --- checkpoint announcements and diagnostics -------------------------------------------------

def checkpoint_announcement(path: str) -> String:
    if not isinstance(path, str) or not path.startswith("/"):
        raise ContractError("bad_event", f"checkpoint announcement must be an absolute path, got {path!r}")
    return String(data=path)


def parse_checkpoint_announcement(msg: String) -> str:
    path = msg.data
    if not path.startswith("/"):
        raise ContractError("bad_event", f"checkpoint announcement must be an absolute path, got {path!r}")
    return path


def counters_status(name: str, counters: dict, message: str = "", level: bytes = DiagnosticStatus.OK,
                    extra: dict | None = None) -> DiagnosticStatus:
    """One node's counters (received/published/rejected/<reason>...) as a DiagnosticStatus."""
    values = {k: str(int(v)) for k, v in sorted(counters.items())}
    values.update({k: str(v) for k, v in (extra or {}).items()})
    return DiagnosticStatus(level=level, name=name, message=message, values=_kv(values))


def diagnostics_array(statuses: list[DiagnosticStatus], stamp=None) -> DiagnosticArray:
    msg = DiagnosticArray(status=statuses)
    if stamp is not None:
        msg.header.stamp = stamp
    return msg


def parse_counters(msg: DiagnosticStatus) -> dict[str, int | str]:
    """Values of a counters status: integers where they parse, strings otherwise."""
    out: dict[str, int | str] = {}
    for key, value in _values(msg).items():
        try:
            out[key] = int(value)
        except ValueError:
            out[key] = value
    return out
