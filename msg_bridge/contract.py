"""The topic contract as pure conversion functions: numpy/Python values <-> standard ROS 2 messages.

No rclpy node, no spinning: messages are plain data classes here, so every function is round-trip tested
without ``rclpy.init()`` (test/test_contract.py).

Per-step messages (observation, representation, action, joint_action, reward) are
``std_msgs/Float64MultiArray`` with ``data = [episode, step, v_0, ..., v_{n-1}]`` and one layout dimension
whose label is ``"episode,step,<label_0>,...,<label_{n-1}>"`` and whose size and stride are ``n + 2``.
float64 holds integer ids exactly up to 2**53.

Events (episode_start/episode_end, nearest_opponent) are ``diagnostic_msgs/DiagnosticStatus`` with
KeyValue values; floats are written with ``repr`` so they parse back bit for bit. An episode event names its
``source``, the bridge that publishes it (its namespace unless told otherwise): a fleet's bridges number
their episodes alike, and (source, episode) tells them apart. Events recorded before the value existed parse
with source "" (a reader takes the namespace they came on).

A new checkpoint is announced on ``checkpoint`` (std_msgs/String) as JSON ``{"path", "sha256"}`` and its bytes
are published on ``checkpoint_data`` (std_msgs/UInt8MultiArray, one layout dimension labelled with the
SHA-256 hex digest), both latched: a node on the trainer's disk loads the path, a robot elsewhere the bytes,
and either only when the SHA-256 is the announced one. A bare absolute path (what a user publishes by hand)
is an announcement without a hash.

The env's spec (``env_spec``, latched) is a ``std_msgs/String`` holding one JSON object: the fields of
``mpr_ros.envs.spec_dict`` (version, name, labels, action spaces, episode length, learner, opponents). Here it
is checked as JSON with a version only; its fields are checked by ``mpr_ros.envs.check_spec``, which the
readers call.
"""
from __future__ import annotations

import array
import functools
import hashlib
import json
import math
import struct
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout, String, UInt8MultiArray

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
    "checkpoint_data": "std_msgs/msg/UInt8MultiArray",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray", "/clock": "rosgraph_msgs/msg/Clock",
    "env_spec": "std_msgs/msg/String",
}
"""Every topic of the graph (relative name, as the nodes create it; absolute where every namespace shares it:
/diagnostics, where diagnostic_aggregator and rqt_robot_monitor listen, and /clock) -> its message type
(README table)."""


# --- per-step arrays ------------------------------------------------------------------------

_CDR_LE = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")
_DIM_TAIL = struct.Struct("<II")
_IDS = struct.Struct("<2d")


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


def _checked_step_values(episode: int, step: int, labels: Sequence[str], values
                         ) -> tuple[int, int, tuple[str, ...], np.ndarray]:
    """What a per-step message is made of, checked: ids, labels, and one finite float64 value per label."""
    episode, step = _check_id("episode", episode), _check_id("step", step)
    labels = tuple(labels)
    _layout_label(labels)  # the labels before the values (cached per label set)
    vals = np.asarray(values, dtype=np.float64).reshape(-1)
    if vals.shape[0] != len(labels):
        raise ContractError("wrong_length", f"{len(labels)} labels {labels} but {vals.shape[0]} values")
    if not np.isfinite(vals).all():
        raise ContractError("non_finite", f"values must be finite, got {vals.tolist()}")
    return episode, step, labels, vals


def pack_step(episode: int, step: int, labels: Sequence[str], values) -> Float64MultiArray:
    """Float64MultiArray for (episode, step) and the labelled values (finite, one per label)."""
    episode, step, labels, vals = _checked_step_values(episode, step, labels, values)
    label = _layout_label(labels)
    n = len(labels) + 2
    msg = Float64MultiArray()
    msg.layout = MultiArrayLayout(dim=[MultiArrayDimension(label=label, size=n, stride=n)], data_offset=0)
    data = array.array("d", (float(episode), float(step)))
    data.frombytes(vals.tobytes())
    msg.data = data
    return msg


@functools.lru_cache(maxsize=64)
def _cdr_prefix(labels: tuple[str, ...]) -> bytes:
    """The bytes of a serialized per-step message of checked ``labels`` before its first value (episode):
    little-endian CDR header, the one layout dimension, data_offset 0, the length of data and its padding."""
    label = _layout_label(labels).encode()
    n = len(labels) + 2
    out = bytearray(_CDR_LE)
    out += _U32.pack(1) + _U32.pack(len(label) + 1) + label + b"\x00"
    out += b"\x00" * (-(len(out) - 4) % 4)  # CDR aligns from the end of the 4-byte header
    out += _DIM_TAIL.pack(n, n) + _DIM_TAIL.pack(0, n)
    out += b"\x00" * (-(len(out) - 4) % 8)
    return bytes(out)


def pack_step_cdr(episode: int, step: int, labels: Sequence[str], values) -> bytes:
    """pack_step's message, serialized (what rclpy's serialize_message gives for it; test/test_contract.py
    holds the two equal), built from a header cached per label set: what the lockstep's nodes publish, as
    ``publisher.publish(bytes)``, so a step pays no message object and no serialization."""
    episode, step, labels, vals = _checked_step_values(episode, step, labels, values)
    return b"".join((_cdr_prefix(labels), _IDS.pack(episode, step), vals.tobytes()))


@functools.lru_cache(maxsize=64)
def _split_label(label: str) -> tuple[str, ...] | None:
    """The value labels of a layout label, or None when it does not start with 'episode,step'."""
    parts = tuple(label.split(","))
    return parts[2:] if parts[:2] == ID_LABELS else None


def step_labels(msg: Float64MultiArray) -> tuple[str, ...]:
    """The value labels (without episode, step) a per-step message declares in its layout."""
    return _labels_of([d.label for d in msg.layout.dim])


def _labels_of(dim_labels: Sequence[str]) -> tuple[str, ...]:
    if len(dim_labels) != 1:
        raise ContractError("bad_layout", f"expected one layout dimension, got {len(dim_labels)}")
    labels = _split_label(dim_labels[0])
    if labels is None:
        raise ContractError("bad_layout", f"layout label must start with 'episode,step', got "
                                          f"{dim_labels[0]!r}")
    return labels


def _is_id(x: float) -> bool:
    return 0.0 <= x < MAX_ID and x == math.floor(x)  # False for NaN as well


def unpack_step(msg: Float64MultiArray, expected_labels: Sequence[str] | None = None) -> StepData:
    """Validate and unpack a per-step message. Raises ContractError naming what was expected."""
    layout = msg.layout
    dims = [(d.label, d.size, d.stride) for d in layout.dim]
    return _checked_step(dims, layout.data_offset, msg.data, expected_labels)


def unpack_step_cdr(raw: bytes, expected_labels: Sequence[str] | None = None) -> StepData:
    """unpack_step of the std_msgs/Float64MultiArray serialized in ``raw`` (little-endian CDR, as rclpy and
    rosbag2 write it), parsed straight from the bytes, without an rclpy message: what a bag's per-step topics
    are read with, and the lockstep's raw subscriptions (test/test_contract.py holds it to rclpy's
    deserialization + unpack_step). Raises
    ContractError("bad_cdr") for bytes that are not such a message, otherwise exactly what unpack_step
    raises."""
    view = memoryview(raw)
    if bytes(view[:4]) != _CDR_LE:
        raise ContractError("bad_cdr", f"expected little-endian CDR (header 00 01 00 00), got "
                                       f"{bytes(view[:4]).hex(' ') or 'no bytes'}")
    try:
        # offsets count from the end of the 4-byte header, which is what CDR aligns to
        pos = 4
        (count,) = _U32.unpack_from(view, pos)
        pos += 4
        if count > len(view):
            raise ValueError(f"{count} layout dimensions")
        dims = []
        for _ in range(count):
            (length,) = _U32.unpack_from(view, pos)
            pos += 4
            if length < 1 or pos + length > len(view) or view[pos + length - 1] != 0:
                raise ValueError("a layout label that is not a NUL-terminated string")
            label = str(view[pos:pos + length - 1], "utf-8")
            pos += length + (-(pos + length - 4)) % 4
            size, stride = _DIM_TAIL.unpack_from(view, pos)
            pos += 8
            dims.append((label, size, stride))
        data_offset, n = _DIM_TAIL.unpack_from(view, pos)
        pos += 8
        pos += (-(pos - 4)) % 8
        if pos + 8 * n != len(view):
            raise ValueError(f"{n} float64 values at byte {pos} of {len(view)}")
        data = _doubles(n).unpack_from(view, pos)
    except (struct.error, ValueError, UnicodeDecodeError) as e:
        raise ContractError("bad_cdr", f"bytes of {len(view)} are not a serialized Float64MultiArray: "
                                       f"{e}") from None
    return _checked_step(dims, data_offset, data, expected_labels)


@functools.lru_cache(maxsize=64)
def _doubles(n: int) -> struct.Struct:
    return struct.Struct(f"<{n}d")


def _checked_step(dims: Sequence[tuple[str, int, int]], data_offset: int, data,
                  expected_labels: Sequence[str] | None) -> StepData:
    labels = _labels_of([label for label, _, _ in dims])
    _, size, stride = dims[0]
    n = len(data)
    if data_offset != 0:
        raise ContractError("bad_layout", f"data_offset must be 0, got {data_offset}")
    if expected_labels is not None:
        expected = tuple(expected_labels)
        if labels != expected:
            raise ContractError("wrong_labels", f"expected labels {expected}, got {labels}")
    if size != len(labels) + 2 or stride != size:
        raise ContractError("bad_layout", f"layout size/stride {size}/{stride} do not match "
                                          f"{len(labels) + 2} labels")
    if n != len(labels) + 2:
        raise ContractError("wrong_length", f"expected {len(labels) + 2} values (episode, step, {labels}), "
                                            f"got {n}")
    episode, step = float(data[0]), float(data[1])
    if not (_is_id(episode) and _is_id(step)):
        raise ContractError("bad_id", f"episode and step must be integers in [0, 2**53), got "
                                      f"{[episode, step]}")
    rest = data[2:]
    if not all(map(math.isfinite, rest)):  # on Python floats: for a few values, faster than numpy's check
        raise ContractError("non_finite", f"values must be finite, got {list(rest)}")
    values = np.array(rest, dtype=np.float64)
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
                  status: str | None = None, source: str = "") -> DiagnosticStatus:
    """episode_start or episode_end as a DiagnosticStatus; the end carries return and steps.

    ``status`` (end only) is ``"complete"`` or ``"aborted"`` (the bridge gave up waiting for actions).
    ``source``: the publishing bridge ("" writes no source value, as events did before it existed).
    """
    if kind not in EVENT_KINDS:
        raise ContractError("bad_event", f"kind must be one of {EVENT_KINDS}, got {kind!r}")
    episode, episode_length = _check_id("episode", episode), _check_id("episode_length", episode_length)
    values = {"episode": str(episode), "opponent": str(opponent), "env": str(env),
              "episode_length": str(episode_length)}
    if source:
        values["source"] = str(source)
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
    """{kind, episode, opponent, env, episode_length, source[, return, steps, status]} from an episode event;
    source "" for an event without one."""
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
    out["source"] = values.get("source", "")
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

@dataclass(frozen=True)
class CheckpointAnnouncement:
    path: str
    """Absolute path on the trainer's disk."""
    sha256: str | None
    """Hex digest of the file's bytes; None for a bare-path announcement."""


def _check_sha256(digest: object) -> str:
    if not isinstance(digest, str) or len(digest) != 64 or set(digest) - set("0123456789abcdef"):
        raise ContractError("bad_event", f"a checkpoint's sha256 must be 64 lowercase hex digits, got "
                                         f"{digest!r}")
    return digest


def checkpoint_announcement(path: str, sha256: str) -> String:
    if not isinstance(path, str) or not path.startswith("/"):
        raise ContractError("bad_event", f"checkpoint announcement must be an absolute path, got {path!r}")
    return String(data=json.dumps({"path": path, "sha256": _check_sha256(sha256)}, sort_keys=True))


def parse_checkpoint_announcement(msg: String) -> CheckpointAnnouncement:
    text = msg.data
    if text.startswith("/"):
        return CheckpointAnnouncement(text, None)
    try:
        fields = json.loads(text)
        path, digest = fields["path"], fields["sha256"]
    except (json.JSONDecodeError, TypeError, KeyError):
        raise ContractError("bad_event", f"checkpoint announcement must be an absolute path or JSON "
                                         f"{{\"path\", \"sha256\"}}, got {text[:80]!r}") from None
    if not isinstance(path, str) or not path.startswith("/"):
        raise ContractError("bad_event", f"checkpoint announcement must be an absolute path, got {path!r}")
    return CheckpointAnnouncement(path, _check_sha256(digest))


def checkpoint_data(data: bytes) -> tuple[UInt8MultiArray, str]:
    """(the checkpoint_data message of a checkpoint file's bytes, their SHA-256 hex digest)."""
    digest = hashlib.sha256(data).hexdigest()
    msg = UInt8MultiArray()
    msg.layout = MultiArrayLayout(dim=[MultiArrayDimension(label=digest, size=len(data), stride=len(data))],
                                  data_offset=0)
    msg.data = array.array("B", data)
    return msg, digest


def parse_checkpoint_data(msg: UInt8MultiArray) -> tuple[bytes, str]:
    """(the bytes, their SHA-256 hex digest); ContractError('bad_hash') when the digest is not the one the
    message's layout states (bytes damaged or forged in transit)."""
    dims = msg.layout.dim
    if len(dims) != 1:
        raise ContractError("bad_layout", f"checkpoint_data: expected one layout dimension, got {len(dims)}")
    stated = _check_sha256(dims[0].label)
    data = bytes(msg.data)
    digest = hashlib.sha256(data).hexdigest()
    if digest != stated or dims[0].size != len(data):
        raise ContractError("bad_hash", f"checkpoint_data: {len(data)} bytes of sha256 {digest}, the message "
                                        f"states {dims[0].size} bytes of sha256 {stated}")
    return data, digest


def env_spec_message(spec: dict) -> String:
    """The env's spec dict as the latched env_spec message (JSON, keys sorted: equal specs, equal bytes)."""
    if not isinstance(spec, dict) or "version" not in spec:
        raise ContractError("bad_spec", f"an env spec must be a dict with a 'version', got {spec!r}")
    try:
        return String(data=json.dumps(spec, sort_keys=True, allow_nan=False))
    except (TypeError, ValueError) as e:
        raise ContractError("bad_spec", f"the env spec is not JSON-able: {e}") from None


def parse_env_spec(text: str) -> dict:
    """The spec dict of an env_spec message's JSON text; ContractError('bad_spec') naming what is wrong."""
    try:
        spec = json.loads(text)
    except (json.JSONDecodeError, TypeError) as e:
        raise ContractError("bad_spec", f"env_spec must hold a JSON object, got {str(text)[:80]!r}: "
                                        f"{e}") from None
    if not isinstance(spec, dict) or not isinstance(spec.get("version"), int):
        raise ContractError("bad_spec", f"env_spec must hold a JSON object with an integer 'version', got "
                                        f"{str(text)[:80]!r}")
    return spec


def counters_status(name: str, counters: dict, message: str = "", level: bytes = DiagnosticStatus.OK,
                    extra: dict | None = None, hardware_id: str = "") -> DiagnosticStatus:
    """One node's counters (received/published/rejected/<reason>...) as a DiagnosticStatus."""
    values = {k: str(int(v)) for k, v in sorted(counters.items())}
    values.update({k: str(v) for k, v in (extra or {}).items()})
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id,
                            values=_kv(values))


WARN_COUNTERS = ("rejected", "action_timeouts", "episodes_aborted", "write_failures", "write_failed",
                 "fit_failed", "bridge_restarts")
"""Counters whose rise makes a node's status WARN (with every ``dropped*`` counter): the node drops messages,
waits in vain or starts over, and goes on."""


def counters_level(counters: dict, before: dict, fault: str | None = None) -> tuple[bytes, str]:
    """(level, message) of a node's status from its counters now and ``before`` (a window earlier).

    ERROR with ``fault`` when the node cannot do its job (no checkpoint loaded, its bag no longer written);
    WARN when a drop or timeout counter (WARN_COUNTERS, ``dropped*``) rose within the window, naming by how
    much; else OK (message "")."""
    if fault:
        return DiagnosticStatus.ERROR, fault
    rose = {k: int(v) - int(before.get(k, 0)) for k, v in sorted(counters.items())
            if (k in WARN_COUNTERS or k.startswith("dropped")) and int(v) > int(before.get(k, 0))}
    if rose:
        return DiagnosticStatus.WARN, ", ".join(f"{k} +{n}" for k, n in rose.items())
    return DiagnosticStatus.OK, ""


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
