"""rosbag2's metadata.yaml (Jazzy, version 9) and the offered-QoS YAML of its topics, ROS-free.

Version 9 writes QoS policies as lower-case names (``keep_last``, ``reliable``, ``volatile``) and
``offered_qos_profiles`` as a YAML list in metadata.yaml; the MCAP channel metadata holds the same list
dumped to a YAML string. Durations are ``{sec, nsec}``; rmw's "infinite" is 9223372036 s 854775807 ns.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from msg_bridge.errors import BagError

# libyaml's C loader and dumper when PyYAML has them (the pure-Python ones took a quarter of a raw bag read)
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)

VERSION = 9
ROS_DISTRO = "jazzy"
METADATA_FILE = "metadata.yaml"
TOP_KEY = "rosbag2_bagfile_information"


def _duration(value) -> dict:
    """{sec, nsec} of an rclpy Duration, an int of nanoseconds or a {sec, nsec} dict."""
    if isinstance(value, dict):
        return {"sec": int(value["sec"]), "nsec": int(value["nsec"])}
    ns = int(getattr(value, "nanoseconds", value))
    return {"sec": ns // 10 ** 9, "nsec": ns % 10 ** 9}


def _policy(value) -> str:
    name = getattr(value, "name", str(value))
    return name.lower()


def qos_dict(profile) -> dict:
    """One offered QoS profile (an rclpy QoSProfile, or anything with its attributes) as rosbag2 v9 has it."""
    return {
        "history": _policy(profile.history),
        "depth": int(profile.depth),
        "reliability": _policy(profile.reliability),
        "durability": _policy(profile.durability),
        "deadline": _duration(profile.deadline),
        "lifespan": _duration(profile.lifespan),
        "liveliness": _policy(profile.liveliness),
        "liveliness_lease_duration": _duration(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def qos_yaml(profiles) -> str:
    """The ``offered_qos_profiles`` channel metadata: a YAML list of profiles ('' when none are known)."""
    dicts = [p if isinstance(p, dict) else qos_dict(p) for p in profiles]
    return yaml.dump(dicts, Dumper=_DUMPER, sort_keys=False).strip() if dicts else ""


def parse_qos_yaml(text: str) -> list[dict]:
    """Profiles from channel metadata or metadata.yaml (a YAML string, a list, or '')."""
    if isinstance(text, list):
        return text
    if not text:
        return []
    try:
        out = yaml.load(text, Loader=_LOADER)
    except yaml.YAMLError as e:
        raise BagError(f"offered_qos_profiles is not YAML: {e}") from None
    return out if isinstance(out, list) else []


@dataclass
class TopicRecord:
    """A topic of a bag, as metadata.yaml lists it."""

    name: str
    type: str
    offered_qos_profiles: list = field(default_factory=list)
    type_description_hash: str = ""
    message_count: int = 0
    serialization_format: str = "cdr"


def metadata_dict(files: list[dict], topics: list[TopicRecord], start_ns: int, end_ns: int,
                  custom_data: dict | None = None) -> dict:
    """The whole metadata.yaml as a dict. ``files``: [{path, start_ns, end_ns, message_count}]."""
    count = sum(t.message_count for t in topics)
    return {TOP_KEY: {
        "version": VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": max(0, end_ns - start_ns)},
        "starting_time": {"nanoseconds_since_epoch": start_ns},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type,
                                "serialization_format": t.serialization_format,
                                "offered_qos_profiles": [p if isinstance(p, dict) else qos_dict(p)
                                                         for p in t.offered_qos_profiles],
                                "type_description_hash": t.type_description_hash},
             "message_count": t.message_count}
            for t in topics],
        # chunk compression lives inside the MCAP file: rosbag2 lists no file/message compression then
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f["path"] for f in files],
        "files": [{"path": f["path"], "starting_time": {"nanoseconds_since_epoch": f["start_ns"]},
                   "duration": {"nanoseconds": max(0, f["end_ns"] - f["start_ns"])},
                   "message_count": f["message_count"]} for f in files],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ROS_DISTRO,
    }}


def dump(metadata: dict) -> str:
    return yaml.dump(metadata, Dumper=_DUMPER, sort_keys=False, default_flow_style=False)


def write_metadata(bag_dir: Path, metadata: dict, sync: bool = True) -> Path:
    """metadata.yaml written atomically (a temporary file renamed over nothing or an older version).

    sync=False leaves the data to the OS: a killed process loses nothing then, only a power cut can, which
    is the price of rewriting the file at every chunk of a recording."""
    path = Path(bag_dir) / METADATA_FILE
    tmp = path.with_name(f".{METADATA_FILE}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(dump(metadata))
            if sync:
                f.flush()
                os.fsync(f.fileno())
    except OSError:
        tmp.unlink(missing_ok=True)  # a full disk: the previous metadata.yaml stays, and no stray part
        raise
    os.replace(tmp, path)
    return path


def read_metadata(bag_dir: Path) -> dict:
    """The rosbag2_bagfile_information dict of a bag directory's metadata.yaml; BagError naming the file."""
    path = Path(bag_dir) / METADATA_FILE
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=_LOADER)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise BagError(f"{path}: not a readable metadata.yaml ({e})") from None
    if not isinstance(data, dict) or not isinstance(data.get(TOP_KEY), dict):
        raise BagError(f"{path}: expected a YAML mapping with the top key {TOP_KEY!r}")
    info = data[TOP_KEY]
    if info.get("storage_identifier") != "mcap":
        raise BagError(f"{path}: storage_identifier is {info.get('storage_identifier')!r}; only 'mcap' "
                       f"bags are read (record with `ros2 bag record -s mcap`)")
    if not isinstance(info.get("relative_file_paths"), list) or not info["relative_file_paths"]:
        raise BagError(f"{path}: relative_file_paths lists no storage file")
    return info
