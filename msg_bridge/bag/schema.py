"""Message definitions for bags: ``ros2msg`` schema text built from the installed .msg files.

rosbag2's convention (MCAP profile ``ros2``): the schema name is ``pkg/msg/Type``, its data the root .msg
text, then for each dependency once, depth first: a line of 80 ``=``, ``MSG: pkg/Type`` and its text. The
ROS wheels install the .msg files under ``<prefix>/share/<pkg>/msg/`` (their Python classes carry no
definition text) and, beside them, ``<Type>.json`` with the type's RIHS01 hash, which rosbag2 records as
``topic_type_hash``. The .msg files are parsed with ``rosidl_adapter`` (the ROS IDL tool chain's own parser).
"""
from __future__ import annotations

import importlib
import json
import os
import re
import sys
from functools import lru_cache
from pathlib import Path

from msg_bridge.errors import BagError

SEPARATOR = "=" * 80
_LONG_TYPE = re.compile(r"^(\s*)([A-Za-z]\w*)/msg/([A-Za-z]\w*)")


def full_type(type_name: str) -> str:
    """'std_msgs/Float64MultiArray' (or 'std_msgs/msg/Float64MultiArray') -> the 'pkg/msg/Type' form."""
    parts = type_name.strip().split("/")
    if len(parts) == 2 and all(parts):
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and parts[1] == "msg" and parts[0] and parts[2]:
        return type_name.strip()
    raise BagError(f"message type must be 'pkg/msg/Type' (or 'pkg/Type'), got {type_name!r}")


def short_type(type_name: str) -> str:
    """'std_msgs/msg/Float64MultiArray' -> 'std_msgs/Float64MultiArray' (the form inside .msg files)."""
    pkg, _, name = full_type(type_name).split("/")
    return f"{pkg}/{name}"


def share_prefixes() -> list[Path]:
    """Install prefixes to search for ``share/<pkg>/msg``: AMENT_PREFIX_PATH, then this interpreter's."""
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(Path(sys.prefix))
    out = []
    for p in prefixes:
        if p not in out:
            out.append(p)
    return out


def interface_file(type_name: str, suffix: str) -> Path:
    pkg, _, name = full_type(type_name).split("/")
    for prefix in share_prefixes():
        path = prefix / "share" / pkg / "msg" / f"{name}{suffix}"
        if path.is_file():
            return path
    raise BagError(f"no {name}{suffix} for {full_type(type_name)} under share/{pkg}/msg/ of "
                   f"{', '.join(map(str, share_prefixes()))}; is the message package installed?")


def _parse(type_name: str, text: str):
    """rosidl_adapter's MessageSpecification of one .msg text (long 'pkg/msg/Type' field types accepted)."""
    from rosidl_adapter.parser import parse_message_string

    pkg, _, name = full_type(type_name).split("/")
    lines = [_LONG_TYPE.sub(r"\1\2/\3", line) for line in text.splitlines()]
    try:
        return parse_message_string(pkg, name, "\n".join(lines))
    except Exception as e:  # rosidl_adapter raises several types, all meaning "not a valid .msg"
        raise BagError(f"cannot parse the definition of {full_type(type_name)}: {e}") from None


def _dependencies(spec) -> list[str]:
    return [f"{f.type.pkg_name}/msg/{f.type.type}" for f in spec.fields if not f.type.is_primitive_type()]


@lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The ``ros2msg`` schema text of a type and all its dependencies, from the installed .msg files."""
    root = full_type(type_name)
    sections, seen = [], set()

    def visit(name: str) -> None:
        if name in seen:
            return
        seen.add(name)
        text = interface_file(name, ".msg").read_text(encoding="utf-8")
        sections.append((name, text))
        for dep in _dependencies(_parse(name, text)):
            visit(dep)

    visit(root)
    out = sections[0][1].rstrip("\n") + "\n"
    for name, text in sections[1:]:
        out += f"{SEPARATOR}\nMSG: {short_type(name)}\n{text.rstrip(chr(10))}\n"
    return out


@lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """The type's RIHS01 hash from its installed .json type description ('' when there is none)."""
    name = full_type(type_name)
    try:
        description = json.loads(interface_file(name, ".json").read_text(encoding="utf-8"))
    except (BagError, ValueError):
        return ""
    for entry in description.get("type_hashes", []):
        if entry.get("type_name") == name:
            return entry.get("hash_string", "")
    return ""


def message_class(type_name: str):
    """The rclpy message class of a type (``std_msgs.msg.Float64MultiArray``)."""
    pkg, _, name = full_type(type_name).split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError):
        raise BagError(f"message type {full_type(type_name)} is not installed (no Python module "
                       f"{pkg}.msg.{name})") from None


def definition_fields(text: str, type_name: str) -> dict[str, tuple[tuple[str, str], ...]]:
    """{'pkg/Type': ((field type, field name), ...)} for the root and every ``MSG:`` section of a schema."""
    chunks = re.split(rf"^{SEPARATOR}\s*$", text, flags=re.MULTILINE)
    out = {}
    for i, chunk in enumerate(chunks):
        name = type_name
        if i:
            head, _, chunk = chunk.lstrip("\n").partition("\n")
            if not head.startswith("MSG: "):
                raise BagError(f"schema of {full_type(type_name)}: section {i} does not start with "
                               f"'MSG: pkg/Type' (got {head!r})")
            name = head[5:].strip()
        spec = _parse(name, chunk)
        out[short_type(name)] = tuple((str(f.type), f.name) for f in spec.fields)
    return out


def check_definition(text: str, type_name: str) -> None:
    """BagError unless a schema (from any writer) has the installed type's fields, section by section.

    Comments, constants, spacing and the order of the sections do not matter; field types and names do.
    """
    ours = definition_fields(message_definition(type_name), type_name)
    theirs = definition_fields(text, type_name)
    for name, fields in ours.items():
        if name not in theirs:
            raise BagError(f"schema of {full_type(type_name)} lacks the definition of {name}")
        if theirs[name] != fields:
            raise BagError(f"schema of {full_type(type_name)}: {name} has fields "
                           f"{[' '.join(f) for f in theirs[name]]}, the installed one has "
                           f"{[' '.join(f) for f in fields]}")
