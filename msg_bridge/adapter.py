"""The topic contract from a robot's own typed topics: the mapping behind adapter_node and its offline twin.

A YAML config (docs/adapter.md has the full format) names the typed topics and how each contract value is
read from their fields:

    env: push
    rate_hz: 10
    topics: {/robot/odom: nav_msgs/msg/Odometry, /robot/cmd_vel: geometry_msgs/msg/Twist, ...}
    observation:
      - {label: target_dx, value: "-/robot/odom:pose.pose.position.x"}
      - "/robot/odom:twist.twist.linear.x"
    ego_action: {source: "/robot/cmd_vel:linear.x,linear.y", values: [[0, 0], [-1, 0], ...]}
    opponent_action: {source: "/other/cmd_vel:linear.x,angular.z", low: -1.0, high: 1.0}
    episodes: {topic: /robot/episode, label_topic: /robot/opponent}
    reward: "/robot/reward:data"

``load_config`` resolves every field path on the rclpy message class of its topic's type and refuses, with one
line naming what was wrong and what was expected, a field that does not exist (naming the type's fields), a
field that is not a number, an unknown type, labels or action spaces that differ from the env's description.
``Sampler`` is the sampling itself, shared by the live node (messages stamped with the middleware's reception
time on the grid, with the node's clock at receipt otherwise, ticks from its timer) and ``convert_bag``
(messages stamped with their bag log_time): the samples are taken on the absolute grid ``k / rate_hz`` (or at
each message of a ``trigger`` topic) from the latest message of every input stamped at or before the tick, so
the two give the same episodes for the same stamped input whatever the timer's jitter. An input with nothing
in the last 2 periods makes the sample a counted drop and aborts the episode: no value is invented, and none
older than 2 periods is used.

No rclpy node here (messages are plain classes), so everything is tested with plain pytest.
"""
from __future__ import annotations

import functools
import math
import operator
import re
import struct
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from msg_bridge import contract
from msg_bridge.bag.schema import full_type, message_class
from msg_bridge.errors import BagError, ContractError

BOOL = "std_msgs/msg/Bool"
STRING = "std_msgs/msg/String"
EPISODE_TYPES = (BOOL, STRING)
INT_TYPES = ("int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64", "byte", "octet")
FLOAT_TYPES = ("float", "double")
NUMERIC_TYPES = INT_TYPES + FLOAT_TYPES + ("boolean",)
STALE_PERIODS = 2
"""An input is stale at a tick when its latest message is older than this many periods."""
STRING_BEGIN, STRING_END = "start", "end"
DEFAULT_LABEL = "unknown"
ROLES = ("observation", "joint_action", "reward", "episode")
"""The contract topics the adapter publishes (relative names)."""
_PART = re.compile(r"^([A-Za-z_]\w*)(?:\[(\d+)\])?$")
_ARRAY = re.compile(r"^(?:sequence<([^,>]+)(?:,\s*(\d+))?>|(.+?)\[(\d*)\])$")


class AdapterConfigError(ValueError):
    """The config cannot be used: the message names the entry, what was wrong and what was expected."""


class MissingValue(Exception):
    """A field that cannot be read from one message (a sequence shorter than the index asked, bytes that are
    not a message of the type)."""


# --- field paths --------------------------------------------------------------------------------

@dataclass(frozen=True)
class FieldRef:
    """One numeric field of a typed topic, resolved on its rclpy message class."""

    topic: str
    path: str
    type: str
    """The field's primitive type (double, int32, boolean...)."""
    get: Any = field(repr=False, compare=False)

    @property
    def integer(self) -> bool:
        return self.type in INT_TYPES or self.type == "boolean"

    def read(self, values: dict) -> float:
        """The field's value from the values one message gave (``extract`` / ``CdrFields``), or the
        MissingValue the message gave instead."""
        if isinstance(values, MissingValue):
            raise values
        return float(values[self.path])


def extract(refs: Sequence[FieldRef], msg) -> dict:
    """{path: value} of the fields of an rclpy message; MissingValue when one is not there."""
    return {ref.path: ref.get(msg) for ref in refs}


def _fields(cls) -> dict[str, str]:
    return dict(cls.get_fields_and_field_types())


def _array_element(ftype: str) -> tuple[str, int | None] | None:
    """(element type, fixed size or None) of an array or sequence field type; None for a scalar."""
    m = _ARRAY.match(ftype)
    if m is None:
        return None
    if m.group(1) is not None:
        return m.group(1).strip(), None
    return m.group(3).strip(), (int(m.group(4)) if m.group(4) else None)


def _getter(steps: list[tuple[str, int | None]]):
    if all(index is None for _, index in steps):
        return operator.attrgetter(".".join(name for name, _ in steps))

    def get(msg):
        value = msg
        for name, index in steps:
            value = getattr(value, name)
            if index is not None:
                if index >= len(value):
                    raise MissingValue(f"{name} holds {len(value)} values, index {index} asked")
                value = value[index]
        return value
    return get


def resolve_field(topic: str, type_name: str, path: str) -> FieldRef:
    """The numeric field ``path`` (``pose.pose.position.x``, ``ranges[3]``) of ``type_name``, or an
    AdapterConfigError naming the type and its fields."""
    try:
        cls = message_class(type_name)
    except BagError as e:
        raise AdapterConfigError(f"{topic}: {e}") from None
    where = full_type(type_name)
    steps: list[tuple[str, int | None]] = []
    parts = path.split(".")
    for i, part in enumerate(parts):
        m = _PART.match(part)
        if m is None:
            raise AdapterConfigError(f"{topic}:{path}: {part!r} is not a field name (expected name or "
                                     f"name[index], joined by '.')")
        name, index = m.group(1), m.group(2)
        fields = _fields(cls)
        if name not in fields:
            raise AdapterConfigError(f"{topic}:{path}: {where} has no field {name!r}; its fields are "
                                     + ", ".join(f"{k} ({v})" for k, v in fields.items()))
        ftype = fields[name]
        element = _array_element(ftype)
        if index is not None:
            if element is None:
                raise AdapterConfigError(f"{topic}:{path}: {where}.{name} is {ftype}, not an array; drop "
                                         f"the [{index}]")
            ftype, size = element
            if size is not None and int(index) >= size:
                raise AdapterConfigError(f"{topic}:{path}: {where}.{name} holds {size} values; index "
                                         f"{index} is out of range")
        elif element is not None:
            raise AdapterConfigError(f"{topic}:{path}: {where}.{name} is an array ({ftype}); pick one "
                                     f"value with {name}[index]")
        steps.append((name, None if index is None else int(index)))
        last = i == len(parts) - 1
        if last:
            if ftype not in NUMERIC_TYPES:
                numeric = [k for k, v in fields.items() if v in NUMERIC_TYPES]
                raise AdapterConfigError(
                    f"{topic}:{path}: {where}.{name} is {ftype}, not a number; expected a numeric field "
                    f"({', '.join(NUMERIC_TYPES)})" + (f", such as {', '.join(numeric)} of {where}" if numeric
                                                       else f" below it: {where}.{name}.<field>"))
        else:
            if "/" not in ftype:
                raise AdapterConfigError(f"{topic}:{path}: {where}.{name} is {ftype}, which has no field "
                                         f"{parts[i + 1]!r}")
            try:
                cls = message_class(ftype)
            except BagError as e:
                raise AdapterConfigError(f"{topic}:{path}: {e}") from None
            where = full_type(ftype)
    return FieldRef(topic, path, ftype, _getter(steps))


def split_source(text: str, what: str) -> tuple[str, list[str]]:
    """'/robot/cmd_vel:linear.x,angular.z' -> ('/robot/cmd_vel', ['linear.x', 'angular.z'])."""
    topic, sep, rest = str(text).strip().partition(":")
    paths = [p.strip() for p in rest.split(",")]
    if not sep or not topic.startswith("/") or not all(paths):
        raise AdapterConfigError(f"{what}: expected 'topic:field.path[,field.path...]' with an absolute "
                                 f"topic, got {text!r}")
    return topic, paths


# --- fields straight from CDR bytes ---------------------------------------------------------------

_PRIMITIVES = {"boolean": ("?", 1), "octet": ("B", 1), "byte": ("B", 1), "char": ("B", 1), "uint8": ("B", 1),
               "int8": ("b", 1), "int16": ("h", 2), "uint16": ("H", 2), "int32": ("i", 4), "uint32": ("I", 4),
               "int64": ("q", 8), "uint64": ("Q", 8), "float": ("f", 4), "double": ("d", 8)}
_U32 = struct.Struct("<I")


def _kind(ftype: str):
    """A field type as the walker reads it: ('p', struct, size), ('s',), ('m', layout), ('a', elem, n)
    with n None for a sequence."""
    element = _array_element(ftype)
    if element is not None:
        return ("a", _kind(element[0]), element[1])
    base = ftype.split("<=")[0]
    if base in _PRIMITIVES:
        fmt, size = _PRIMITIVES[base]
        return ("p", struct.Struct("<" + fmt), size)
    if base == "string":
        return ("s",)
    if "/" in base:
        return ("m", _layout(full_type(base)))
    raise AdapterConfigError(f"field type {ftype} cannot be read from CDR bytes (wstring and the like)")


@functools.lru_cache(maxsize=None)
def _layout(type_name: str) -> tuple:
    return tuple((name, _kind(ftype)) for name, ftype in _fields(message_class(type_name)).items())


class _Done(Exception):
    """Every wanted field is read: the rest of the message need not be walked."""


class CdrFields:
    """The numeric fields a config reads from one type, parsed straight from the message's CDR bytes (as
    rclpy and rosbag2 hand them over: little-endian, XCDR1 alignment) without building the rclpy message:
    a nav_msgs/Odometry costs rclpy's deserialization most of a sample otherwise. test_adapter holds it to
    rclpy's deserialization + the attribute getters."""

    def __init__(self, type_name: str, paths: Sequence[str]):
        self.layout = _layout(full_type(type_name))
        self.paths = tuple(paths)
        self.want = set(self.paths)
        # nested messages flattened into one list of steps, each path joined once here, not per message
        self.ops = self._flatten(self.layout, "")

    def _flatten(self, layout, prefix: str) -> list:
        ops = []
        for name, kind in layout:
            path = prefix + name
            if kind[0] == "p":
                ops.append((0, kind[2], kind[1], path))
            elif kind[0] == "s":
                ops.append((1, 4, None, path))
            elif kind[0] == "m":
                ops += self._flatten(kind[1], path + ".")
            elif kind[1][0] == "p":  # an array of numbers: only the indices asked are read
                picks = tuple((int(p[len(path) + 1:-1]), p) for p in self.paths
                              if re.fullmatch(re.escape(path) + r"\[\d+\]", p))
                ops.append((3, kind[1][2], (kind[1][1], kind[2], picks), path))
            else:  # arrays and sequences of strings or messages: walked by _value
                ops.append((2, 0, kind, path))
        return ops

    def __call__(self, data: bytes) -> dict:
        view = memoryview(data)
        if bytes(view[:4]) != b"\x00\x01\x00\x00":
            raise MissingValue(f"bytes that are not little-endian CDR (header {bytes(view[:4]).hex(' ')})")
        out: dict = {}
        want, total, pos = self.want, len(self.want), 4
        try:
            for op, size, how, path in self.ops:
                if op == 0:
                    pos += (-(pos - 4)) % size
                    if path in want:
                        out[path] = how.unpack_from(view, pos)[0]
                        if len(out) == total:
                            break
                    pos += size
                elif op == 1:
                    pos += (-(pos - 4)) % 4
                    (length,) = _U32.unpack_from(view, pos)
                    pos += 4 + length
                    if pos > len(view):
                        raise ValueError(f"a string of {length} bytes ends past the message")
                elif op == 3:
                    unpack, n, picks = how
                    if n is None:
                        pos += (-(pos - 4)) % 4
                        (n,) = _U32.unpack_from(view, pos)
                        pos += 4
                    if n:
                        pos += (-(pos - 4)) % size
                    if pos + n * size > len(view):
                        raise ValueError(f"{n} values of {size} bytes at byte {pos}")
                    for i, key in picks:
                        if i < n:
                            out[key] = unpack.unpack_from(view, pos + i * size)[0]
                    pos += n * size
                    if len(out) == total:
                        break
                else:
                    pos = self._value(how, view, pos, path, out, want)
        except _Done:
            pass
        except (struct.error, IndexError, ValueError) as e:
            raise MissingValue(f"{len(data)} bytes do not hold the message's fields: {e}") from None
        missing = [p for p in self.paths if p not in out]
        if missing:
            raise MissingValue(f"the message holds no {', '.join(missing)} (a sequence shorter than the "
                               f"index)")
        return out

    def _walk(self, layout, view, pos: int, prefix: str, out: dict, want: set) -> int:
        for name, kind in layout:
            pos = self._value(kind, view, pos, prefix + name, out, want)
        return pos

    def _value(self, kind, view, pos: int, path: str, out: dict, want: set) -> int:
        tag = kind[0]
        if tag == "p":
            size = kind[2]
            pos += (-(pos - 4)) % size
            if path in want:
                out[path] = kind[1].unpack_from(view, pos)[0]
                if len(out) == len(want):
                    raise _Done
            return pos + size
        if tag == "s":
            pos += (-(pos - 4)) % 4
            (length,) = _U32.unpack_from(view, pos)
            if pos + 4 + length > len(view):
                raise ValueError(f"a string of {length} bytes at byte {pos}")
            return pos + 4 + length
        if tag == "m":
            return self._walk(kind[1], view, pos, path + ".", out, want)
        elem, n = kind[1], kind[2]
        if n is None:
            pos += (-(pos - 4)) % 4
            (n,) = _U32.unpack_from(view, pos)
            pos += 4
        if elem[0] == "p":  # a block of primitives: only the indices asked are read
            size = elem[2]
            if n:
                pos += (-(pos - 4)) % size
            if pos + n * size > len(view):
                raise ValueError(f"{n} values of {size} bytes at byte {pos}")
            for i in range(n):
                key = f"{path}[{i}]"
                if key in want:
                    out[key] = elem[1].unpack_from(view, pos + i * size)[0]
                    if len(out) == len(want):
                        raise _Done
            return pos + n * size
        for i in range(n):
            pos = self._value(elem, view, pos, f"{path}[{i}]", out, want)
        return pos


# --- values: linear expressions over fields -------------------------------------------------------

@dataclass(frozen=True)
class Expression:
    """A labelled value: constant + sum of coefficient * field (``a - b``, ``-2*x``, ``x + 0.5``)."""

    label: str
    text: str
    terms: tuple[tuple[float, FieldRef], ...]
    constant: float = 0.0

    @property
    def topics(self) -> set[str]:
        return {ref.topic for _, ref in self.terms}

    def evaluate(self, latest: dict) -> float:
        value = self.constant
        for coef, ref in self.terms:
            value += coef * ref.read(latest[ref.topic])
        return value


def _number(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise AdapterConfigError(f"{where}: {text!r} is neither a number nor 'topic:field.path'") from None
    if not math.isfinite(value):
        raise AdapterConfigError(f"{where}: {text!r} is not a finite number")
    return value


def parse_expression(text: str, label: str, types: dict[str, str], where: str) -> Expression:
    """Terms separated by ' + ' or ' - ' (with spaces); each term a number, 'topic:path' or 'k*topic:path'."""
    tokens = str(text).split()
    if not tokens:
        raise AdapterConfigError(f"{where}: empty value; expected 'topic:field.path' or a sum of them")
    terms, constant, sign, expect_term = [], 0.0, 1.0, True
    for tok in tokens:
        if not expect_term:
            if tok not in ("+", "-"):
                raise AdapterConfigError(f"{where}: expected ' + ' or ' - ' between terms of {text!r}, got "
                                         f"{tok!r}")
            sign, expect_term = (1.0 if tok == "+" else -1.0), True
            continue
        s = sign
        if tok[:1] in "+-" and len(tok) > 1:
            s, tok = (s if tok[0] == "+" else -s), tok[1:]
        coef = 1.0
        if "*" in tok:
            k, _, tok = tok.partition("*")
            coef = _number(k, where)
        if ":" in tok:
            topic, paths = split_source(tok, where)
            if len(paths) != 1:
                raise AdapterConfigError(f"{where}: one field per term, got {tok!r}")
            if topic not in types:
                raise AdapterConfigError(f"{where}: topic {topic} is not listed under 'topics' (with its "
                                         f"type); listed: {', '.join(types) or 'none'}")
            terms.append((s * coef, resolve_field(topic, types[topic], paths[0])))
        else:
            constant += s * coef * _number(tok, where)
        expect_term = False
    if expect_term:
        raise AdapterConfigError(f"{where}: {text!r} ends with an operator")
    if not terms:
        raise AdapterConfigError(f"{where}: {text!r} reads no topic field (a constant is no observation)")
    return Expression(label, str(text), tuple(terms), constant)


# --- actions --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ActionMap:
    """How one agent's action is read: discrete (an integer field, or the index of the row of ``values``
    that the fields equal) or continuous (floats within [low, high])."""

    role: str
    refs: tuple[FieldRef, ...]
    discrete: bool
    n: int = 0
    values: np.ndarray | None = field(default=None, compare=False)
    tolerance: float = 1e-6
    low: tuple[float, ...] = ()
    """Continuous: the lowest value of each field."""
    high: tuple[float, ...] = ()
    labels: tuple[str, ...] = ()

    @property
    def topics(self) -> set[str]:
        return {ref.topic for ref in self.refs}

    @property
    def rows(self) -> list[tuple[float, ...]]:
        return [] if self.values is None else self._rows

    def __post_init__(self):
        rows = [] if self.values is None else [tuple(map(float, row)) for row in self.values]
        object.__setattr__(self, "_rows", rows)

    @property
    def size(self) -> int:
        return 1 if self.discrete else len(self.refs)

    def bounds_text(self) -> str:
        """'[-1, 1]' for one bound on every value, '[0, 1] x [-1, 1]' per value."""
        pairs = sorted(set(zip(self.low, self.high)))
        if len(pairs) == 1:
            return f"[{pairs[0][0]:g}, {pairs[0][1]:g}]"
        return " x ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(self.low, self.high))

    def message_labels(self) -> tuple[str, ...]:
        return (f"{self.role}_action",) if self.discrete else tuple(f"{self.role}_{x}" for x in self.labels)

    def read(self, latest: dict) -> tuple[list[float] | None, str]:
        """(values, '') or (None, why the fields give no valid action)."""
        raw = [ref.read(latest[ref.topic]) for ref in self.refs]
        what = f"{self.role} action {', '.join(f'{r.topic}:{r.path}' for r in self.refs)} = {raw}"
        if not all(map(math.isfinite, raw)):
            return None, f"{what}: not finite"
        if not self.discrete:
            if any(v < lo or v > hi for v, lo, hi in zip(raw, self.low, self.high)):
                return None, f"{what}: outside {self.bounds_text()}"
            return raw, ""
        if self.values is not None:
            for i, row in enumerate(self.rows):  # a handful of rows: plain Python beats numpy's call overhead
                if all(abs(v - r) <= self.tolerance for v, r in zip(raw, row)):
                    return [float(i)], ""
            return None, f"{what}: equals no row of values {self.values.tolist()} (within {self.tolerance:g})"
        value = raw[0]
        if value != int(value) or not 0 <= value < self.n:
            return None, f"{what}: expected an integer in 0..{self.n - 1}"
        return [value], ""


def _space(spec, role: str):
    if spec is None:
        return None
    return spec.action_space if role == "ego" else spec.opponent_action_space


def _bounds(value, n: int) -> tuple[float, ...] | None:
    """One bound for every field, or one per field, as n floats; None when it is neither."""
    values = tuple(value) if isinstance(value, (list, tuple)) else (value,) * n
    if len(values) != n or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return None
    return tuple(float(v) for v in values)


def parse_action(entry, role: str, types: dict[str, str], spec) -> ActionMap:
    where = f"{role}_action"
    if isinstance(entry, str):
        entry = {"source": entry}
    if not isinstance(entry, dict) or "source" not in entry:
        raise AdapterConfigError(f"{where}: expected 'topic:field[,field...]' or a mapping with 'source' "
                                 f"(and values / n / low, high, labels), got {entry!r}")
    unknown = set(entry) - {"source", "values", "tolerance", "n", "low", "high", "labels"}
    if unknown:
        raise AdapterConfigError(f"{where}: unknown keys {sorted(unknown)}; expected source, values, "
                                 f"tolerance, n, low, high, labels")
    topic, paths = split_source(entry["source"], where)
    if topic not in types:
        raise AdapterConfigError(f"{where}: topic {topic} is not listed under 'topics' (with its type)")
    refs = tuple(resolve_field(topic, types[topic], p) for p in paths)
    space = _space(spec, role)
    if "values" in entry:
        values = np.asarray(entry["values"], dtype=np.float64)
        if values.ndim != 2 or values.shape[1] != len(refs) or values.shape[0] < 1:
            raise AdapterConfigError(f"{where}: values must be a list of rows of {len(refs)} numbers (one "
                                     f"per field of {entry['source']!r}), got {entry['values']!r}")
        n = values.shape[0]
        action = ActionMap(role, refs, True, n, values, float(entry.get("tolerance", 1e-6)))
    elif len(refs) == 1 and refs[0].integer and "low" not in entry:
        n = entry.get("n", space.n if space is not None and space.discrete else None)
        if not isinstance(n, int) or n < 1:
            raise AdapterConfigError(f"{where}: the integer field {entry['source']!r} needs 'n' (actions "
                                     f"0..n-1), got {n!r}")
        action = ActionMap(role, refs, True, n)
    else:
        box = space if space is not None and not space.discrete else None
        low = _bounds(entry.get("low", box.low if box else None), len(refs))
        high = _bounds(entry.get("high", box.high if box else None), len(refs))
        if low is None or high is None or not all(lo < hi for lo, hi in zip(low, high)):
            raise AdapterConfigError(f"{where}: continuous fields {entry['source']!r} need bounds low < "
                                     f"high, each one number or a list of one per field ({len(refs)}), got "
                                     f"low {entry.get('low')!r}, high {entry.get('high')!r} (or use 'values' "
                                     f"for discrete actions)")
        default = list(box.labels) if box else [re.sub(r"\W+", "_", p).strip("_") for p in paths]
        labels = entry.get("labels", default)
        labels = tuple(str(x) for x in labels)
        if len(labels) != len(refs):
            raise AdapterConfigError(f"{where}: {len(refs)} fields but {len(labels)} labels {list(labels)}")
        action = ActionMap(role, refs, False, low=low, high=high, labels=labels)
    if space is not None:
        if space.discrete != action.discrete:
            kinds = ["continuous", "discrete"]
            raise AdapterConfigError(f"{where}: env {spec.name!r} has {kinds[space.discrete]} {role} actions "
                                     f"({space}), the config reads {kinds[action.discrete]} ones")
        if action.discrete and action.n != space.n:
            raise AdapterConfigError(f"{where}: env {spec.name!r} has {space.n} {role} actions, the config "
                                     f"maps {action.n}")
        if not action.discrete and action.labels != tuple(space.labels):
            raise AdapterConfigError(f"{where}: env {spec.name!r} labels the {role} action values "
                                     f"{list(space.labels)}, the config {list(action.labels)}")
    return action


# --- episodes -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class EpisodeSource:
    """Where episodes begin and end: a Bool topic (true begins, false ends), a String topic ('start' or
    'start:LABEL' begins, 'end' ends), or fixed windows of ``window`` samples."""

    topic: str | None = None
    type: str | None = None
    window: int | None = None
    label: str = DEFAULT_LABEL
    label_topic: str | None = None
    episode_length: int = 0
    """The most steps of an episode; it ends (complete) when it reaches them."""


def parse_episodes(entry, types: dict[str, str], spec) -> EpisodeSource:
    if not isinstance(entry, dict):
        raise AdapterConfigError(f"episodes: expected a mapping with 'topic' (std_msgs/Bool or String) or "
                                 f"'window' (samples per episode), got {entry!r}")
    unknown = set(entry) - {"topic", "window", "label", "label_topic", "episode_length"}
    if unknown:
        raise AdapterConfigError(f"episodes: unknown keys {sorted(unknown)}; expected topic or window, "
                                 f"label, label_topic, episode_length")
    if ("topic" in entry) == ("window" in entry):
        raise AdapterConfigError("episodes: give exactly one of 'topic' (a std_msgs/Bool or std_msgs/String "
                                 "topic) and 'window' (samples per episode)")
    label = str(entry.get("label", DEFAULT_LABEL)).strip()
    if not label:
        raise AdapterConfigError("episodes: label must be a non-empty string")
    label_topic = entry.get("label_topic")
    if label_topic is not None:
        if types.get(label_topic) is None or full_type(types[label_topic]) != STRING:
            raise AdapterConfigError(f"episodes: label_topic {label_topic} must be listed under 'topics' as "
                                     f"{STRING}, got {types.get(label_topic)!r}")
    if "window" in entry:
        window = entry["window"]
        if isinstance(window, bool) or not isinstance(window, int) or window < 2:
            raise AdapterConfigError(f"episodes: window must be an integer >= 2 (samples per episode), got "
                                     f"{window!r}")
        return EpisodeSource(window=window, label=label, label_topic=label_topic, episode_length=window - 1)
    topic = entry["topic"]
    kind = types.get(topic)
    if kind is None or full_type(kind) not in EPISODE_TYPES:
        raise AdapterConfigError(f"episodes: topic {topic} must be listed under 'topics' as {BOOL} or "
                                 f"{STRING}, got {kind!r}")
    length = entry.get("episode_length", getattr(spec, "episode_length", None))
    if isinstance(length, bool) or not isinstance(length, int) or length < 1:
        raise AdapterConfigError(f"episodes: episode_length (the most steps of an episode) must be an "
                                 f"integer >= 1, got {length!r}")
    return EpisodeSource(topic=topic, type=full_type(kind), label=label, label_topic=label_topic,
                         episode_length=length)


# --- the whole config -----------------------------------------------------------------------------

@dataclass(frozen=True)
class AdapterConfig:
    env: str
    rate_hz: float
    topics: dict[str, str]
    """Every typed topic the config reads -> its type ('pkg/msg/Type')."""
    observation: tuple[Expression, ...]
    ego_action: ActionMap
    opponent_action: ActionMap
    episodes: EpisodeSource
    reward: Expression | None = None
    trigger: str | None = None
    """Sample at each message of this topic instead of the clock's grid."""

    @property
    def period_ns(self) -> int:
        return int(round(1e9 / self.rate_hz))

    @property
    def obs_labels(self) -> tuple[str, ...]:
        return tuple(e.label for e in self.observation)

    @property
    def joint_action_labels(self) -> tuple[str, ...]:
        return self.ego_action.message_labels() + self.opponent_action.message_labels()

    @property
    def inputs(self) -> tuple[str, ...]:
        """Topics sampled at each tick (checked for staleness)."""
        used = set().union(*(e.topics for e in self.observation), self.ego_action.topics,
                           self.opponent_action.topics, self.reward.topics if self.reward else set())
        return tuple(t for t in self.topics if t in used)

    @property
    def field_refs(self) -> list[FieldRef]:
        """Every field the config reads."""
        refs = [ref for e in self.observation for _, ref in e.terms]
        refs += list(self.ego_action.refs) + list(self.opponent_action.refs)
        return refs + ([ref for _, ref in self.reward.terms] if self.reward else [])

    @property
    def event_topics(self) -> tuple[str, ...]:
        return tuple(t for t in (self.episodes.topic, self.episodes.label_topic) if t)


def load_config(source, spec=None) -> AdapterConfig:
    """An AdapterConfig from a YAML file path or an already parsed mapping.

    ``spec``: the env's description (mpr_ros.envs.EnvDescription or anything with obs_labels, action_space,
    opponent_action_space, episode_length, name), or None for an env mpr_ros does not describe; with it the
    observation labels and both action spaces must match it.
    """
    if isinstance(source, (str, Path)):
        import yaml

        path = Path(source)
        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8"))
        except OSError as e:
            raise AdapterConfigError(f"cannot read the adapter config {path}: {e.strerror}") from None
        except yaml.YAMLError as e:
            raise AdapterConfigError(f"{path} is not valid YAML: {e}") from None
    else:
        data = source
    if not isinstance(data, dict):
        raise AdapterConfigError(f"the adapter config must be a mapping, got {type(data).__name__}")
    keys = {"env", "rate_hz", "trigger", "topics", "observation", "ego_action", "opponent_action", "episodes",
            "reward"}
    unknown = set(data) - keys
    if unknown:
        raise AdapterConfigError(f"unknown keys {sorted(unknown)}; expected {', '.join(sorted(keys))}")
    missing = [k for k in ("env", "rate_hz", "topics", "observation", "ego_action", "opponent_action",
                           "episodes") if k not in data]
    if missing:
        raise AdapterConfigError(f"the adapter config lacks {', '.join(missing)}")
    env = str(data["env"])
    rate = data["rate_hz"]
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0 < rate <= 10000:
        raise AdapterConfigError(f"rate_hz must be a number in (0, 10000], got {rate!r}")
    topics_in = data["topics"]
    if not isinstance(topics_in, dict) or not topics_in:
        raise AdapterConfigError("topics must map each typed topic to its type, e.g. "
                                 "{/robot/odom: nav_msgs/msg/Odometry}")
    types = {}
    for topic, kind in topics_in.items():
        if not isinstance(topic, str) or not topic.startswith("/"):
            raise AdapterConfigError(f"topics: {topic!r} is not an absolute topic name")
        try:
            message_class(str(kind))
            types[topic] = full_type(str(kind))
        except BagError as e:
            raise AdapterConfigError(f"topics: {topic}: {e}") from None
    entries = data["observation"]
    if not isinstance(entries, list) or not entries:
        raise AdapterConfigError("observation must be a non-empty list of 'topic:field.path' entries (or "
                                 "{label: ..., value: ...})")
    wanted = tuple(spec.obs_labels) if spec is not None else None
    if wanted is not None and len(entries) != len(wanted):
        raise AdapterConfigError(f"observation: env {spec.name!r} observes {len(wanted)} values "
                                 f"{list(wanted)}, the config maps {len(entries)}")
    observation = []
    for i, item in enumerate(entries):
        where = f"observation[{i}]"
        if isinstance(item, dict):
            if set(item) - {"label", "value"} or "value" not in item:
                raise AdapterConfigError(f"{where}: expected {{label: ..., value: 'topic:field.path'}}, got "
                                         f"{item!r}")
            text, label = item["value"], item.get("label")
        else:
            text, label = item, None
        if label is None:
            label = wanted[i] if wanted else re.sub(r"\W+", "_", str(text)).strip("_")
        observation.append(parse_expression(str(text), str(label), types, f"{where} ({label})"))
    labels = tuple(e.label for e in observation)
    try:  # the checks every observation message will pass
        contract.pack_step(0, 0, labels, [0.0] * len(labels))
    except ContractError as e:
        raise AdapterConfigError(f"observation labels: {e}") from None
    if wanted is not None and labels != wanted:
        raise AdapterConfigError(f"observation labels {list(labels)} differ from env {spec.name!r}'s "
                                 f"{list(wanted)}")
    reward = None
    if data.get("reward") is not None:
        reward = parse_expression(str(data["reward"]), "reward", types, "reward")
    trigger = data.get("trigger")
    config = AdapterConfig(env, float(rate), types, tuple(observation),
                           parse_action(data["ego_action"], "ego", types, spec),
                           parse_action(data["opponent_action"], "opponent", types, spec),
                           parse_episodes(data["episodes"], types, spec), reward, trigger)
    if trigger is not None and trigger not in config.inputs:
        raise AdapterConfigError(f"trigger {trigger!r} must be one of the sampled topics "
                                 f"{list(config.inputs)}")
    if spec is not None and config.joint_action_labels != tuple(spec.joint_action_labels):
        raise AdapterConfigError(f"joint action labels {list(config.joint_action_labels)} differ from env "
                                 f"{spec.name!r}'s {list(spec.joint_action_labels)}")
    return config


# --- sampling -------------------------------------------------------------------------------------

@dataclass
class Output:
    """What a tick produced: a contract message for ``role`` (observation, joint_action, reward, episode),
    or a drop (``role`` 'drop', ``reason``, ``text``), at ``stamp`` (ns)."""

    role: str
    stamp: int
    msg: Any = None
    reason: str = ""
    text: str = ""


@dataclass
class _Episode:
    id: int
    label: str
    samples: int = 0
    ret: float = 0.0
    started: bool = False
    actions: list | None = None


class Sampler:
    """Typed messages in, contract messages out: ``receive`` each message (or ``receive_raw`` its CDR bytes)
    with its stamp (ns), ``advance`` the clock; each returns the Outputs of the ticks it processed, in
    order."""

    HISTORY = 64
    """Messages kept per input, to take at each tick the latest one stamped at or before it."""

    def __init__(self, config: AdapterConfig, first_episode: int = 0, source: str = ""):
        self.config = config
        self.source = source
        """What the episode events name as their source (contract.episode_event)."""
        self.period = config.period_ns
        self.stale_ns = STALE_PERIODS * self.period
        self.history: dict[str, deque] = {t: deque(maxlen=self.HISTORY) for t in config.inputs}
        refs: dict[str, dict[str, FieldRef]] = {t: {} for t in config.inputs}
        for ref in config.field_refs:
            refs[ref.topic][ref.path] = ref
        self._refs = {t: tuple(r.values()) for t, r in refs.items()}
        self._cdr = {t: CdrFields(config.topics[t], [r.path for r in self._refs[t]]) for t in config.inputs}
        self.events: deque = deque()
        self.label = config.episodes.label
        self.next_episode = first_episode
        self.episode: _Episode | None = None
        self.last_tick: int | None = None
        self.counters: Counter = Counter()
        self._obs_labels = config.obs_labels
        self._joint_labels = config.joint_action_labels
        self._inputs = config.inputs
        self._obs_topics = set().union(*(e.topics for e in config.observation))
        self._action_topics = config.ego_action.topics | config.opponent_action.topics
        self._reward_topics = config.reward.topics if config.reward is not None else set()

    # --- input ---------------------------------------------------------------------------------
    def receive(self, topic: str, msg, stamp: int) -> list[Output]:
        """An rclpy message of a config topic, stamped ``stamp`` (ns)."""
        values = None
        if topic in self.history:
            try:
                values = extract(self._refs[topic], msg)
            except MissingValue as e:
                values = MissingValue(f"{topic}: {e}")
        return self._receive(topic, msg, values, stamp)

    def receive_raw(self, topic: str, data: bytes, stamp: int) -> list[Output]:
        """The CDR bytes of a sampled topic's message (a raw subscription, a bag), stamped ``stamp`` (ns)."""
        try:
            values = self._cdr[topic](data)
        except MissingValue as e:
            values = MissingValue(f"{topic}: {e}")
        return self._receive(topic, None, values, stamp)

    def _receive(self, topic: str, msg, values, stamp: int) -> list[Output]:
        out: list[Output] = []
        if self.config.trigger is None:
            out += self.advance(stamp - 1)
        if topic in self.history:
            self.history[topic].append((stamp, values))
            self.counters["messages_received"] += 1
        elif topic in self.config.event_topics:
            self.events.append((stamp, topic, msg))
            self.counters["events_received"] += 1
        else:
            return out
        if topic == self.config.trigger:
            out += self._tick(stamp)
        return out

    def advance(self, now: int) -> list[Output]:
        """Process every grid tick k * period <= now not processed yet (none with a trigger topic)."""
        if self.config.trigger is not None:
            return []
        k = now // self.period
        if self.last_tick is None:
            self.last_tick = k - 1
        out: list[Output] = []
        while self.last_tick < k:
            self.last_tick += 1
            out += self._tick(self.last_tick * self.period)
        return out

    # --- one tick ------------------------------------------------------------------------------
    def _tick(self, tau: int) -> list[Output]:
        out: list[Output] = []
        while self.events and self.events[0][0] <= tau:
            _, topic, msg = self.events.popleft()
            self._event(topic, msg, tau, out)
        src = self.config.episodes
        if self.episode is None and src.window is not None:
            self._begin(tau)
        if self.episode is None:
            return out
        self._sample(tau, out)
        return out

    def _latest(self, topic: str, tau: int):
        """(stamp, msg) of the latest message on topic stamped at or before tau, or None."""
        q = self.history[topic]
        while len(q) > 1 and q[1][0] <= tau:  # older messages can no longer be the latest at a later tick
            q.popleft()
        if q and q[0][0] <= tau:
            return q[0]
        return None

    def _event(self, topic: str, msg, tau: int, out: list[Output]) -> None:
        src = self.config.episodes
        if topic == src.label_topic:
            label = str(msg.data).strip()
            if label:
                self.label = label
            else:
                self._drop(out, tau, "bad_label", f"{topic}: an empty opponent label; keeping {self.label!r}")
            return
        if src.type == BOOL:
            begin = bool(msg.data)
        else:
            text = str(msg.data).strip()
            if text == STRING_END:
                begin = False
            elif text == STRING_BEGIN or text.startswith(STRING_BEGIN + ":"):
                begin = True
                label = text[len(STRING_BEGIN) + 1:].strip()
                if label:
                    self.label = label
            else:
                self._drop(out, tau, "bad_episode_event", f"{topic}: {text!r}; expected '{STRING_BEGIN}', "
                                                          f"'{STRING_BEGIN}:LABEL' or '{STRING_END}'")
                return
        if begin:
            if self.episode is not None:
                self.counters["begin_while_open"] += 1
                return
            self._begin(tau)
        elif self.episode is None:
            self.counters["end_while_closed"] += 1
        else:
            self._end(tau, out, "complete")

    def _begin(self, tau: int) -> None:
        self.episode = _Episode(self.next_episode, self.label)

    def _end(self, tau: int, out: list[Output], status: str) -> None:
        ep, self.episode = self.episode, None
        if ep is None or not ep.started:
            return
        steps = ep.samples - 1
        if status == "complete" and steps < 1:
            status = "aborted"
            self.counters["episodes_too_short"] += 1
        src = self.config.episodes
        out.append(Output("episode", tau, contract.episode_event(
            contract.EPISODE_END, ep.id, ep.label, self.config.env, src.episode_length, ret=ep.ret,
            steps=max(steps, 0), status=status, source=self.source)))
        self.counters[f"episodes_{status}"] += 1

    def _drop(self, out: list[Output], tau: int, reason: str, text: str) -> None:
        self.counters["dropped"] += 1
        self.counters[f"dropped_{reason}"] += 1
        out.append(Output("drop", tau, reason=reason, text=text))

    def _sample(self, tau: int, out: list[Output]) -> None:
        ep = self.episode
        t = ep.samples
        final = t >= self.config.episodes.episode_length
        latest, stale = {}, []
        for topic in self._inputs:
            got = self._latest(topic, tau)
            if got is None or tau - got[0] > self.stale_ns:
                stale.append((topic, None if got is None else (tau - got[0]) / 1e9))
            else:
                latest[topic] = got[1]
        if stale:
            needed = self._obs_topics | (set() if final else self._action_topics) \
                | (self._reward_topics if t >= 1 else set())
            stale = [(topic, age) for topic, age in stale if topic in needed]
        problem, reason = "", "stale"
        if stale:
            problem = "; ".join(f"{topic}: " + ("no message yet" if age is None
                                                else f"last message {age:.3f} s old") for topic, age in stale)
            problem += f" (expected one within {STALE_PERIODS} periods, {self.stale_ns / 1e9:g} s)"
        try:
            if not problem:
                obs = [e.evaluate(latest) for e in self.config.observation]
                if not all(map(math.isfinite, obs)):
                    problem, reason = f"observation {dict(zip(self._obs_labels, obs))} is not finite", \
                        "non_finite"
            actions = None
            if not problem and not final:
                ego, why = self.config.ego_action.read(latest)
                opp, why2 = self.config.opponent_action.read(latest) if ego is not None else (None, "")
                if ego is None or opp is None:
                    problem, reason = why or why2, "bad_action"
                else:
                    actions = ego + opp
            reward = None
            if not problem and t >= 1 and self.config.reward is not None:
                reward = self.config.reward.evaluate(latest)
                if not math.isfinite(reward):
                    problem, reason = f"reward {reward} is not finite", "non_finite"
        except MissingValue as e:
            problem, reason = str(e), "missing_field"
        if problem:
            where = f"episode {ep.id} step {t}"
            if ep.started:
                self._drop(out, tau, reason, f"{where}: {problem}; the episode is aborted")
                self._end(tau, out, "aborted")
            else:  # nothing published yet: the episode starts at its first complete sample
                self.counters[f"waiting_{reason}"] += 1
            return
        if not ep.started:  # an episode's id is taken by its first sample, so ids have no holes
            ep.started = True
            self.next_episode += 1
            out.append(Output("episode", tau, contract.episode_event(
                contract.EPISODE_START, ep.id, ep.label, self.config.env,
                self.config.episodes.episode_length, source=self.source)))
            self.counters["episodes_started"] += 1
        out.append(Output("observation", tau, contract.pack_step(ep.id, t, self._obs_labels, obs)))
        if t >= 1:
            out.append(Output("joint_action", tau, contract.pack_step(ep.id, t - 1, self._joint_labels,
                                                                      ep.actions)))
            if reward is not None:
                ep.ret += reward
                out.append(Output("reward", tau, contract.pack_step(ep.id, t - 1, ("reward",), [reward])))
        ep.actions = actions
        ep.samples += 1
        self.counters["samples_published"] += 1
        if final:
            self._end(tau, out, "complete")


# --- offline --------------------------------------------------------------------------------------

def sample_messages(config: AdapterConfig, messages: Iterable[tuple[int, str, Any]],
                    first_episode: int = 0, source: str = "") -> tuple[list[Output], Counter]:
    """The Outputs of (stamp ns, topic, message) triples, sampled as the live node samples them: in stamp
    order (stable), the clock advanced to each stamp, and one period past the last one. A message is an rclpy
    message, or the CDR bytes of a sampled topic's message. ``source``: what the episode events name."""
    sampler = Sampler(config, first_episode, source)
    out: list[Output] = []
    last = None
    for stamp, topic, msg in sorted(messages, key=lambda m: m[0]):
        raw = isinstance(msg, (bytes, bytearray, memoryview))
        out += sampler.receive_raw(topic, msg, stamp) if raw else sampler.receive(topic, msg, stamp)
        last = stamp
    if last is not None:
        out += sampler.advance(last + sampler.period)
    return out, sampler.counters


def convert_bag(config: AdapterConfig, in_bag, out_bag, namespace: str = "/mpr") -> dict:
    """A bag of typed robot topics -> a contract bag (``namespace``/observation, joint_action, reward,
    episode) that trainer_node --bags reads. Messages are stamped with their log_time (the time they were
    received, as the live node stamps them). Returns a report (counters, episodes, drops by reason)."""
    from msg_bridge.bag import BagReader, BagWriter
    from msg_bridge.qos import TOPIC_QOS

    reader = BagReader(in_bag)
    topics = reader.topics
    for topic, kind in config.topics.items():
        info = topics.get(topic)
        if info is None:
            raise BagError(f"{reader.path}: no topic {topic} ({kind}); the bag has "
                           + ", ".join(f"{t} ({i.type})" for t, i in sorted(topics.items())))
        if full_type(info.type) != kind:
            raise BagError(f"{reader.path}: topic {topic} has type {info.type}, the config expects {kind}")
    from rclpy.serialization import deserialize_message

    classes = {topic: reader.message_class(topic) for topic in config.topics}  # schemas checked
    inputs = set(config.inputs)

    def messages():
        for m in reader.messages(list(config.topics)):
            if m.topic in inputs:
                yield m.log_time, m.topic, m.data
                continue
            try:
                yield m.log_time, m.topic, deserialize_message(m.data, classes[m.topic])
            except Exception as e:  # rclpy raises a bare RuntimeError on bad CDR
                raise BagError(f"{reader.path}: a message on {m.topic} (log_time {m.log_time}) does not "
                               f"deserialize as {m.type}: {e}") from None
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    outputs, counters = sample_messages(config, messages(), source=ns or "/")
    drops: Counter = Counter()
    with BagWriter(out_bag) as writer:
        channels = {}
        for o in outputs:
            if o.role == "drop":
                drops[o.reason] += 1
                continue
            if o.role not in channels:
                channels[o.role] = writer.add_topic(f"{ns}/{o.role}", contract.TOPIC_TYPES[o.role],
                                                    [TOPIC_QOS[o.role]])
            writer.write_message(channels[o.role], o.msg, log_time=o.stamp, publish_time=o.stamp)
    return {"in": str(reader.path), "out": str(Path(out_bag).absolute()), "counters": dict(counters),
            "drops": dict(drops), "recovery": reader.describe()}


def describe(config: AdapterConfig) -> str:
    """One line for logs: what is read from where."""
    src = config.episodes
    episodes = (f"windows of {src.window} samples" if src.window else
                f"{src.topic} ({src.type.rsplit('/', 1)[-1]}), at most {src.episode_length} steps")
    sampling = f"at each {config.trigger} message" if config.trigger else f"at {config.rate_hz:g} Hz"
    return (f"env {config.env}: {len(config.observation)} observation values {list(config.obs_labels)} from "
            f"{', '.join(config.inputs)} {sampling}; joint action {list(config.joint_action_labels)}; "
            f"episodes {episodes}; reward {'from ' + config.reward.text if config.reward else 'not mapped'}")
