"""A bag that goes on in a next file (a respawned recorder: BagWriter(append=True)) and a bag whose disk
fills up (a 2 MiB tmpfs, root only), read back with our reader, the mcap library and rosbags."""
import os
import subprocess

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rclpy.serialization import serialize_message

from msg_bridge.bag import BagError, BagReader, BagWriter
from msg_bridge.bag import metadata as meta
from msg_bridge.bag.cli import reindex
from msg_bridge.contract import pack_step
from msg_bridge.qos import STEP_QOS

OBS = "/mpr/observation"
TYPE = "std_msgs/msg/Float64MultiArray"


def write(bag: BagWriter, channel: int, episode: int, steps: int, width: int = 6, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    for t in range(steps):
        msg = pack_step(episode, t, tuple(f"x{i}" for i in range(width)), rng.standard_normal(width))
        bag.write(channel, serialize_message(msg), log_time=10 ** 9 * (episode * 100 + t + 1))


def test_a_bag_goes_on_in_its_next_file_after_its_writer_was_killed(tmp_path):
    path = tmp_path / "run"
    first = BagWriter(path, flush_interval=1000.0, chunk_size=2000)
    obs = first.add_topic(OBS, TYPE, [STEP_QOS])
    write(first, obs, 0, 40)
    flushed = first.stats.messages  # what a SIGKILL now leaves: the open chunk is lost
    assert 0 < flushed < 40
    first._file.close()  # the process dies: no summary, no last flush
    with pytest.raises(BagError, match="already exists"):
        BagWriter(path)
    second = BagWriter(path, append=True)
    obs2 = second.add_topic(OBS, TYPE, [STEP_QOS])
    events = second.add_topic("/mpr/episode_note", TYPE, [STEP_QOS])
    write(second, obs2, 1, 30)
    write(second, events, 1, 5)
    second.close()
    assert second.file.name == "run_1.mcap"
    info = meta.read_metadata(path)
    assert info["relative_file_paths"] == ["run_0.mcap", "run_1.mcap"]
    assert [f["message_count"] for f in info["files"]] == [flushed, 35]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts == {OBS: flushed + 30, "/mpr/episode_note": 5} and info["message_count"] == flushed + 35
    assert info["starting_time"]["nanoseconds_since_epoch"] == 10 ** 9
    assert sum(1 for _ in BagReader(path).messages()) == flushed + 35
    reindex(path, in_place=True)
    with AnyReader([path]) as reader:
        assert sum(1 for _ in reader.messages()) == flushed + 35
    for name, n in (("run_0.mcap", flushed), ("run_1.mcap", 35)):
        with open(path / name, "rb") as f:
            assert sum(1 for _ in make_reader(f).iter_messages()) == n


@pytest.fixture
def tmpfs(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("mounting a 2 MiB tmpfs needs root (mount -t tmpfs)")
    mount = tmp_path / "small"
    mount.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)], capture_output=True,
                       text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_a_full_disk_ends_the_bag_at_its_last_whole_chunk_with_one_clear_error(tmpfs, compression):
    path = tmpfs / "run"
    bag = BagWriter(path, chunk_size=64 * 1024, compression=compression)
    obs = bag.add_topic(OBS, TYPE, [STEP_QOS])
    written = 0
    with pytest.raises(BagError) as err:
        for e in range(100000):
            write(bag, obs, e, 50, width=200, seed=e)
            written += 50
    text = str(err.value)
    assert f"bag {path}: writing " in text and "No space left on device" in text, text
    assert "bytes left on its filesystem" in text and "the bag ends at its last whole chunk" in text, text
    assert bag.failed == text and bag.closed
    kept = bag.stats.messages
    assert 0 < kept <= written and f"{bag.stats.chunks} chunks with {kept} messages" in text
    bag.close()  # nothing more to do, and no second error
    assert sum(1 for _ in BagReader(path).messages()) == kept
    with open(bag.file, "rb") as f:
        reader = make_reader(f)
        assert sum(1 for _ in reader.iter_messages()) == kept
        assert reader.get_summary().statistics.message_count == kept
    assert meta.read_metadata(path)["message_count"] == kept
    assert sorted(p.name for p in path.iterdir()) == ["metadata.yaml", "run_0.mcap"]  # no stray temporary
    with AnyReader([path]) as reader:
        assert sum(1 for _ in reader.messages()) == kept
