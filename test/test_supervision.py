"""mpr_graph's supervision, by killing real node processes: a SIGKILLed recorder comes back and adds the next
file to the same bag, which then lacks only the messages in flight while no recorder listened; a killed
trainer comes back and goes on; a killed encoder_node or agent_node (required) stops the graph. A full disk
(a 2 MiB tmpfs, root only) ends the bag at its last whole chunk and stops the trainer's writes, and the
episodes go on.

Graphs on ROS_DOMAIN_ID 120..123 (this module's own), localhost discovery.
"""
import ast
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray

from conftest import gone, graph_env, started_pids
from msg_bridge.bag import metadata as meta
from msg_bridge.bag.cli import reindex
from msg_bridge.bag.reader import BagReader
from msg_bridge.contract import unpack_step
from mpr_ros.checkpoint import load_checkpoint
from mpr_ros.nodes.graph import RECORDER_READY

DOMAIN = 120  # 120..123: this module's own (test_trainer_restart 124..125)


class Graph:
    """mpr_graph as a process, its output collected line by line."""

    def __init__(self, args, cwd: Path, domain: int):
        self.proc = subprocess.Popen([sys.executable, "-m", "mpr_ros.nodes.launch", *args], cwd=cwd,
                                     env=graph_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        self.lines: list[str] = []
        self.thread = threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True)
        self.thread.start()

    @property
    def text(self) -> str:
        return "".join(self.lines)

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = re.search(pattern, self.text)
            if m:
                return m
            if self.proc.poll() is not None:
                time.sleep(0.5)
                m = re.search(pattern, self.text)
                if m:
                    return m
                raise AssertionError(f"mpr_graph exited ({self.proc.returncode}) before {pattern!r}:\n"
                                     f"{self.text}")
            time.sleep(0.1)
        raise AssertionError(f"no {pattern!r} within {timeout} s:\n{self.text}")

    def episodes(self) -> int:
        return len(re.findall(r"\[monitor\] episode \d+ ", self.text))

    def pid(self, node: str) -> int:
        return [int(p) for p in re.findall(rf"\[launch\] (?:started|respawn \d+ of) {node} \(pid (\d+)\)",
                                           self.text)][-1]

    def finish(self, timeout: float) -> str:
        self.proc.wait(timeout=timeout)
        self.thread.join(timeout=10)
        return self.text

    def __enter__(self) -> "Graph":
        return self

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None:  # a failed wait: nothing may outlive the test
            self.proc.kill()
            self.finish(30)


def bridge_counters(text: str) -> dict:
    return ast.literal_eval(re.search(r"\[simulator_bridge\] .*done: \d+ episodes, (\{.*\})", text).group(1))


def test_a_killed_recorder_adds_the_next_file_and_the_bag_lacks_only_what_was_in_flight(
        tmp_path, reliability):
    bag = tmp_path / "bag"
    episodes = 1000
    with Graph(["--episodes", str(episodes), "--ns", "/t_respawn", "--record", str(bag), "--train",
                "--refit-every", "100000", "--train-output", str(tmp_path / "train" / "phi.safetensors"),
                "--respawn-delay", "0.5"], tmp_path, DOMAIN) as graph:
        graph.wait_for(r"\[monitor\] episode 5 ", 240)
        os.kill(graph.pid("recorder"), signal.SIGKILL)
        killed_at = graph.episodes()
        graph.wait_for(r"\[launch\] respawn 1 of recorder", 30)
        # the respawned recorder has matched every publisher (discovery takes seconds under load): from here
        # on it records, so the bag's gap ends here, provided the graph still runs
        ready = re.escape(RECORDER_READY)
        graph.wait_for(rf"(?s)\[recorder\] [^\n]*{ready}.*\[recorder\] [^\n]*{ready}", 60)
        back_at = graph.episodes()
        assert back_at < episodes and graph.proc.poll() is None, \
            "the graph ended before the respawned recorder matched its publishers: more --episodes here"
        os.kill(graph.pid("trainer_node"), signal.SIGKILL)
        graph.wait_for(r"\[launch\] respawn 1 of trainer_node", 30)
        graph.wait_for(r"(?s)\[trainer_node\] [^\n]*sources: .*\[trainer_node\] [^\n]*sources: ", 120)
        out = graph.finish(300)
    assert graph.proc.returncode == 0, out
    assert killed_at < episodes, out
    assert "[launch] recorder (respawn) exited with code -9: restarting in 0.5 s (1 of 5)" in out
    assert "[launch] recorder: exit code 0 (respawned 1 times)" in out
    assert "[launch] trainer_node: exit code 0 (respawned 1 times)" in out
    assert all(gone(pid) for pid in started_pids(out).values())

    info = meta.read_metadata(bag)
    assert info["relative_file_paths"] == ["bag_0.mcap", "bag_1.mcap"], info
    counters = bridge_counters(out)
    assert counters["episodes_complete"] == episodes, counters  # the graph played on through both kills
    published = counters["observations_published"] + counters.get("observations_republished", 0)
    ours = Counter()
    keys = []
    for m in BagReader(bag).messages():
        ours[m.topic] += 1
        if m.topic == "/t_respawn/observation":
            step = unpack_step(deserialize_message(m.data, Float64MultiArray))
            keys.append((step.key, m.publish_time))
    assert sum(f["message_count"] for f in info["files"]) == sum(ours.values())

    # the killed file has no summary; reindexed, every tool reads both files and finds the same messages
    reindex(bag, in_place=True)
    from mcap.reader import make_reader
    theirs = Counter()
    for name in info["relative_file_paths"]:
        with open(bag / name, "rb") as f:
            for _, channel, _ in make_reader(f).iter_messages():
                theirs[channel.topic] += 1
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as reader:
        rosbags = Counter(c.topic for c, _, _ in reader.messages())
    assert theirs == ours, (ours, theirs)
    # rosbags opens the two-file bag; it yields a topic's messages of the first file's channel only when
    # the files' channels differ (the second recorder saw other publishers' QoS on diagnostics), so the step
    # topics are compared
    for topic in ("/t_respawn/observation", "/t_respawn/action", "/t_respawn/episode"):
        assert rosbags[topic] == ours[topic], (topic, ours, rosbags)

    # what is missing is one run of consecutive steps: the kill's unflushed chunk and the restart's gap
    per_episode = published // episodes
    expected = [(e, t) for e in range(episodes) for t in range(per_episode)]
    present = {k for k, _ in keys}
    missing = [i for i, k in enumerate(expected) if k not in present]
    assert missing and missing == list(range(missing[0], missing[-1] + 1)), missing
    assert missing[-1] + 1 < len(expected), \
        (f"no observation recorded after the gap ({len(missing)} missing from step index {missing[0]} to the "
         f"end; killed at episode {killed_at}, respawned recorder ready at {back_at}): "
         + "\n".join(line for line in out.splitlines() if "[recorder]" in line or "[launch]" in line))
    # the first file may keep no observation at all (the kill took its one unflushed chunk)
    times = dict(keys)
    gap = (f"a gap of {(times[expected[missing[-1] + 1]] - times[expected[missing[0] - 1]]) / 1e9:.2f} s"
           if missing[0] else "from the graph's start (the first file kept no observation)")
    lost_events = 2 * episodes - ours["/t_respawn/episode"]
    print(f"recorder SIGKILLed at episode {killed_at} of {episodes}, the respawned one ready at episode "
          f"{back_at}: {len(missing)} of {published} observations ({len(missing) / published:.1%}) and "
          f"{lost_events} of {2 * episodes} episode events missing, {gap}; bag {dict(ours)}")
    assert len(ours) >= 6  # every topic came back in the second file
    reliability("the recorder SIGKILLed mid-run (mpr_graph --record)", 1, 1,
                f"the graph played on, the recorder came back with the next bag file; the bag lacks "
                f"{len(missing)} of {published} observations, one run of steps around the kill, and every "
                f"reader opens it after mpr_bag reindex")


@pytest.mark.parametrize("node", ["encoder_node", "agent_node"])
def test_a_required_node_killed_stops_the_graph(tmp_path, node, reliability):
    with Graph(["--episodes", "0", "--ns", f"/t_required_{node}"], tmp_path,
               DOMAIN + 1 + (node == "agent_node")) as graph:
        graph.wait_for(r"\[monitor\] episode 1 ", 240)
        os.kill(graph.pid(node), signal.SIGKILL)
        out = graph.finish(120)
    assert graph.proc.returncode == 1, out
    assert f"[launch] {node} (required) exited by itself with code -9: stopping 2 running node(s)" in out, out
    assert "respawn" not in out
    assert all(gone(pid) for pid in started_pids(out).values())
    reliability("encoder_node or agent_node SIGKILLed (required)", 1, 1,
                "mpr_graph stops the graph naming the node and its exit code, and leaves no process behind")


TMPFS_SIZE = "2m"


@pytest.fixture
def small_disks(tmp_path):
    """Two 2 MiB tmpfs mounts (the recorder's, the trainer's), unmounted at the end also on failure."""
    if os.geteuid() != 0:
        pytest.skip("mounting a 2 MiB tmpfs needs root (mount -t tmpfs)")
    mounts = [tmp_path / "bagfs", tmp_path / "trainfs"]
    done = []
    try:
        for m in mounts:
            m.mkdir()
            r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={TMPFS_SIZE}", "tmpfs", str(m)],
                               capture_output=True, text=True)
            if r.returncode != 0:
                pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
            done.append(m)
        yield mounts
    finally:
        for m in reversed(done):
            subprocess.run(["umount", "-l", str(m)], check=False)


def test_a_full_disk_ends_the_bag_at_a_whole_chunk_stops_the_trainer_s_writes_and_the_episodes_go_on(
        tmp_path, small_disks, reliability):
    bagfs, trainfs = small_disks
    (bagfs / "filler").write_bytes(bytes(2 * 1024 * 1024 - 256 * 1024))  # 256 KiB left for the bag
    bag, out = bagfs / "bag", trainfs / "phi.safetensors"
    with Graph(["--episodes", "0", "--ns", "/t_full", "--opponents", "train", "--record", str(bag), "--train",
                "--refit-every", "3", "--epochs", "1", "--train-output", str(out)], tmp_path,
               DOMAIN + 3) as graph:
        graph.wait_for(r"\[recorder\] .*recording stopped", 300)
        graph.wait_for(r"\[trainer_node\] .*could not write checkpoint", 300)
        after = graph.episodes()
        graph.wait_for(rf"\[monitor\] episode {after + 3} ", 120)  # the episodes go on
        graph.proc.send_signal(signal.SIGINT)
        text = graph.finish(120)
    assert graph.proc.returncode == 0, text
    errors = re.findall(r"\[recorder\] \[ERROR\].*", text)
    assert len(errors) == 1, errors  # one clear error
    assert f"bag {bag}: writing " in errors[0] and "bytes left on its filesystem" in errors[0], errors
    assert "No space left on device" in errors[0]
    kept = int(re.search(r"chunks with (\d+) messages", errors[0]).group(1))
    assert "respawn" not in text  # nothing died

    ours = sum(1 for _ in BagReader(bag).messages())
    from mcap.reader import make_reader
    with open(bag / "bag_0.mcap", "rb") as f:
        theirs = sum(1 for _ in make_reader(f).iter_messages())
    assert ours == theirs == kept > 0
    assert meta.read_metadata(bag)["message_count"] == kept

    trainer_errors = re.findall(r"\[trainer_node\] \[ERROR\].*", text)
    assert trainer_errors and all("could not write checkpoint" in e and "No space left on device" in e
                                  and "bytes left on its filesystem" in e
                                  for e in trainer_errors), trainer_errors
    versions = sorted(trainfs.glob("phi_*.safetensors"))
    assert not [p for p in trainfs.iterdir() if p.name.startswith(".")], list(trainfs.iterdir())  # no partial
    for p in versions:
        load_checkpoint(p)  # each whole
    last = versions[-1] if versions else "none yet"
    assert f"still announcing {last}" in trainer_errors[-1], trainer_errors
    reliability("a full disk under the recorder and the trainer", 2, 2,
                f"2 MiB filesystems: the bag kept {kept} messages in whole chunks, {len(trainer_errors)} "
                f"checkpoint writes refused with one clear error each, the last good checkpoint still "
                f"announced, and the episodes went on")
    print(f"full disk: the bag kept {kept} messages in whole chunks; {len(trainer_errors)} checkpoint writes "
          f"refused, {last} still announced; {graph.episodes()} episodes")
