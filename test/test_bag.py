"""Bags (msg_bridge.bag) read back by independent readers: the mcap library, rosbags; and rosbags-written bags
read by ours. No ROS graph here (test_recorder.py records a live one); rclpy only serializes.
"""
import array
import dataclasses
import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import Float64MultiArray, String

from msg_bridge.bag import BagError, BagReader, BagWriter, load_episodes
from msg_bridge.bag.schema import message_definition, type_hash
from msg_bridge.contract import episode_event, pack_step
from msg_bridge.qos import STEP_QOS
from mpr_ros.envs.push import EGO_OBS_LABELS
from mpr_ros.fit import FitConfig, estimate_d2, group_by_label
from mpr_ros.nodes.bag_training import fit_from_bags
from mpr_ros.policy import SHIPPED_CHECKPOINT, load_learner
from mpr_ros.simulation import Simulation

REPO = Path(__file__).resolve().parents[1]
SAMPLE_TEST = REPO / "bags" / "push_test"
SAMPLE_SAMPLING = REPO / "bags" / "push_sampling"
F64 = "std_msgs/msg/Float64MultiArray"
STATUS = "diagnostic_msgs/msg/DiagnosticStatus"
JOINT = ("ego_action", "opponent_action")
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def plain(value):
    """An rclpy or a rosbags message as nested dicts/lists of Python scalars (bytes fields as ints)."""
    if hasattr(value, "get_fields_and_field_types"):
        return {k: plain(getattr(value, k)) for k in value.get_fields_and_field_types()}
    if dataclasses.is_dataclass(value):
        # rosbags lists a type's constants (upper case) among its fields; ROS field names are lower case
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if not f.name.startswith("__") and not f.name.isupper()}
    if isinstance(value, (list, tuple, array.array, np.ndarray)):
        return [plain(x) for x in value]
    if isinstance(value, bytes) and len(value) == 1:
        return value[0]
    if isinstance(value, np.generic):
        return value.item()
    return value


def random_episodes(n, seed, opponents="train"):
    """(episode id, label, obs (T+1, 6), ego actions, opponent actions, rewards); uniformly random ego."""
    sim = Simulation("push", opponents, seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        e, label, obs = sim.start_episode()
        observations, ego, opp, rewards = [obs], [], [], []
        for _ in range(sim.episode_length):
            obs, joint, reward, _ = sim.step(int(rng.integers(5)))
            observations.append(obs)
            ego.append(joint[0])
            opp.append(joint[1])
            rewards.append(reward)
        out.append((e, label, np.array(observations), np.array(ego), np.array(opp), np.array(rewards)))
    return out


def contract_messages(episodes, ns="/mpr", label=lambda lab: lab):
    """(topic, type, rclpy message) in the order the graph publishes them."""
    for e, lab, obs, ego, opp, rewards in episodes:
        t_len = len(ego)
        yield f"{ns}/episode", STATUS, episode_event("episode_start", e, label(lab), "push", t_len)
        for t in range(t_len + 1):
            yield f"{ns}/observation", F64, pack_step(e, t, EGO_OBS_LABELS, obs[t])
            if t < t_len:
                yield f"{ns}/joint_action", F64, pack_step(e, t, JOINT, [ego[t], opp[t]])
                yield f"{ns}/reward", F64, pack_step(e, t, ("reward",), [rewards[t]])
        yield f"{ns}/episode", STATUS, episode_event("episode_end", e, label(lab), "push", t_len,
                                                     float(rewards.sum()), t_len)


def write_ours(path, messages, **kwargs):
    with BagWriter(path, **kwargs) as bag:
        channels = {}
        for i, (topic, type_name, msg) in enumerate(messages):
            if topic not in channels:
                channels[topic] = bag.add_topic(topic, type_name, [STEP_QOS])
            bag.write(channels[topic], serialize_message(msg), 1000 + i, 500 + i)
    return path


@pytest.fixture(scope="module")
def episodes():
    return random_episodes(24, seed=3)


@pytest.fixture(scope="module")
def our_bag(tmp_path_factory, episodes):
    return write_ours(tmp_path_factory.mktemp("ours") / "run", list(contract_messages(episodes)),
                      chunk_size=8 * 1024)


def test_mcap_library_reads_our_bag(our_bag, episodes):
    files = sorted(our_bag.iterdir())
    assert [f.name for f in files] == ["metadata.yaml", "run_0.mcap"]
    mcap_file = our_bag / "run_0.mcap"
    with open(mcap_file, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        header = reader.get_header()
        assert header.profile == "ros2"
        assert {s.name: s.encoding for s in summary.schemas.values()} == {STATUS: "ros2msg", F64: "ros2msg"}
        for s in summary.schemas.values():
            assert s.data.decode() == message_definition(s.name)
            assert "=" * 80 + "\nMSG: " in s.data.decode()  # dependencies appended, rosbag2's way
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == {"/mpr/episode", "/mpr/observation", "/mpr/joint_action", "/mpr/reward"}
        for c in channels.values():
            assert c.message_encoding == "cdr"
            assert c.metadata["topic_type_hash"].startswith("RIHS01_")
            assert "reliability: reliable" in c.metadata["offered_qos_profiles"]
        assert summary.statistics.message_count == sum(3 + 3 * len(ep[3]) for ep in episodes)
        assert summary.statistics.chunk_count == len(summary.chunk_indexes) > 10  # 8 KiB chunks
        assert all(ci.message_index_offsets for ci in summary.chunk_indexes)
        theirs = [(c.topic, m.log_time, m.publish_time, m.data) for _, c, m in reader.iter_messages()]
        assert [m.name for m in reader.iter_metadata()] == ["rosbag2"]
    ours = [(m.topic, m.log_time, m.publish_time, m.data) for m in BagReader(our_bag).messages()]
    assert ours == theirs
    # every chunk's CRC and the whole record stream, by the library's streaming reader
    with open(mcap_file, "rb") as f:
        records = list(StreamReader(f, validate_crcs=True).records)
    assert sum(type(r).__name__ == "Message" for r in records) == len(ours)


def test_rosbags_reads_every_topic_of_a_recorded_bag():
    """bags/push_test (recorded from the graph, every topic): rosbags finds the same types, counts, values."""
    ours = BagReader(SAMPLE_TEST)
    decoded = list(ours.decoded())
    assert ours.complete, ours.describe()
    expected_types = {"/mpr/observation": F64, "/mpr/representation": F64, "/mpr/action": F64,
                      "/mpr/joint_action": F64, "/mpr/reward": F64, "/mpr/episode": STATUS,
                      "/mpr/nearest_opponent": STATUS,
                      "/mpr/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
                      "/clock": "rosgraph_msgs/msg/Clock"}
    with AnyReader([SAMPLE_TEST], default_typestore=TYPESTORE) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in conns.items()} == expected_types
        assert {t: c.msgcount for t, c in conns.items()} == {t: i.message_count
                                                             for t, i in ours.topics.items()}
        theirs = [(c.topic, ts, plain(reader.deserialize(raw, c.msgtype))) for c, ts, raw in
                  reader.messages()]
    # 10 episodes of 25 steps: T+1 observations, representations and readings, T of the rest
    counts = {t: c.msgcount for t, c in conns.items()}
    assert counts["/mpr/observation"] == counts["/mpr/representation"] == 260
    assert counts["/mpr/nearest_opponent"] == 260
    assert counts["/mpr/action"] == counts["/mpr/joint_action"] == counts["/mpr/reward"] == 250
    assert counts["/mpr/episode"] == 20
    assert sorted(theirs, key=lambda x: (x[1], x[0])) == sorted(
        [(m.topic, m.log_time, plain(msg)) for m, msg in decoded], key=lambda x: (x[1], x[0]))
    # the values make sense on their own: per episode the rewards sum to the episode_end's return
    rewards, returns = {}, {}
    for topic, _, msg in theirs:
        if topic == "/mpr/reward":
            rewards.setdefault(int(msg["data"][0]), []).append(msg["data"][2])
        elif topic == "/mpr/episode" and msg["name"] == "episode_end":
            values = {kv["key"]: kv["value"] for kv in msg["values"]}
            returns[int(values["episode"])] = float(values["return"])
            assert values["opponent"] == "d=0.5"
    assert sorted(returns) == list(range(10))
    for e, ret in returns.items():
        assert len(rewards[e]) == 25
        assert sum(rewards[e]) == pytest.approx(ret, abs=1e-9)


def rosbags_qos(depth):
    inf = QosTime(9223372036, 854775807)
    return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE, QosDurability.VOLATILE, inf, inf,
               QosLiveliness.AUTOMATIC, inf, False)


def test_foreign_bag_written_by_rosbags_trains_our_trainer(tmp_path, episodes):
    """rosbags' own Writer and serializer, another namespace, no topic hash, version 8: only the contract."""
    bag = tmp_path / "foreign"
    with RosbagsWriter(bag, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for i, (topic, type_name, msg) in enumerate(contract_messages(episodes, ns="/robot1/mpr")):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, type_name, typestore=TYPESTORE,
                                                     offered_qos_profiles=[rosbags_qos(100)])
            # rebuild the message in rosbags' own types: nothing of rclpy's serialization goes in
            cls = TYPESTORE.types[type_name]
            if type_name == F64:
                d = msg.layout.dim[0]
                dim = TYPESTORE.types["std_msgs/msg/MultiArrayDimension"](label=d.label, size=d.size,
                                                                          stride=d.stride)
                layout = TYPESTORE.types["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0)
                theirs = cls(layout=layout, data=np.array(msg.data, dtype=np.float64))
            else:
                kv = TYPESTORE.types["diagnostic_msgs/msg/KeyValue"]
                theirs = cls(level=0, name=msg.name, message=msg.message, hardware_id=msg.hardware_id,
                             values=[kv(key=v.key, value=v.value) for v in msg.values])
            writer.write(conns[topic], 10 ** 9 + 1000 * i, TYPESTORE.serialize_cdr(theirs, type_name))
    found = load_episodes([bag], env="push", obs_labels=EGO_OBS_LABELS)
    assert not found.failures
    assert found.bags[0].namespaces == ("/robot1/mpr",)
    got = found.episodes
    assert [(e.episode_id, e.label) for e in got] == [(ep[0], ep[1]) for ep in episodes]
    for e, ep in zip(got, episodes):
        np.testing.assert_array_equal(e.obs, ep[2].astype(np.float32))
        np.testing.assert_array_equal(e.actions, ep[3])
        np.testing.assert_array_equal(e.opponent_actions, ep[4])
        assert e.ret == pytest.approx(float(ep[5].sum()), abs=1e-12)
    report = fit_from_bags([bag], tmp_path / "phi.safetensors", FitConfig(epochs=2, seed=0),
                           start=SHIPPED_CHECKPOINT, log=lambda line: None)
    labels = sorted(group_by_label(got))
    assert report["d2"]["labels"] == labels
    np.testing.assert_allclose(report["d2"]["matrix"], estimate_d2(got, labels)[1])
    assert len(report["losses"]) == 2 and all(np.isfinite(report["losses"]))
    assert (tmp_path / "phi.json").is_file()
    # the checkpoint is one encoder_node loads (policy.load_learner is what it calls)
    learner, metadata = load_learner(tmp_path / "phi.safetensors")
    assert metadata["opponents"] == labels and learner.phi is not None


def test_message_index_records_are_the_mcap_librarys():
    from mcap.data_stream import RecordBuilder
    from mcap.records import MessageIndex

    from msg_bridge.bag.writer import message_index

    records = [(10 ** 18 + i, 37 * i) for i in range(50)]
    builder = RecordBuilder()
    MessageIndex(channel_id=3, records=records).write(builder)
    assert message_index(3, records) == builder.end()


def test_bare_mcap_and_truncated_file_recover_every_whole_chunk(tmp_path, our_bag):
    """Cut the file anywhere: exactly the messages of the chunks written whole before the cut come back."""
    src = our_bag / "run_0.mcap"
    data = src.read_bytes()
    with open(src, "rb") as f:
        summary = make_reader(f).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    bare = BagReader(src)  # a bare .mcap, no metadata.yaml
    all_messages = list(bare.messages())
    assert bare.complete and len(all_messages) == summary.statistics.message_count
    for cut_chunk in (1, len(chunks) // 2, len(chunks) - 1):
        c = chunks[cut_chunk]
        end = c.chunk_start_offset + c.chunk_length // 2  # in the middle of chunk number cut_chunk
        cut = tmp_path / f"cut_{cut_chunk}" / f"cut_{cut_chunk}_0.mcap"
        cut.parent.mkdir()
        cut.write_bytes(data[:end])
        reader = BagReader(cut.parent)
        got = list(reader.messages())
        (rec,) = reader.recovery
        assert not rec.complete and rec.chunks == cut_chunk
        assert "truncated chunk record" in rec.problem and str(cut) in rec.describe()
        assert rec.bytes_read <= c.chunk_start_offset + c.chunk_length
        # log_time grows with the write order here, so the whole chunks before the cut hold exactly these
        expected = [m for m in all_messages if m.log_time < c.message_start_time]
        assert got == expected and len(got) > 0


def _digest(folder):
    return {p: (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_bad_bags_fail_alone_with_the_file_and_the_problem(tmp_path, our_bag, episodes):
    folder = tmp_path / "bags"
    folder.mkdir()
    shutil.copytree(our_bag, folder / "good")
    good = (our_bag / "run_0.mcap").read_bytes()
    (folder / "bare.mcap").write_bytes(good)  # a good bag without its directory and metadata.yaml
    with open(our_bag / "run_0.mcap", "rb") as f:
        first_chunk = min(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    (folder / "empty.mcap").write_bytes(b"")
    (folder / "truncated.mcap").write_bytes(good[:first_chunk.chunk_start_offset + 100])
    corrupt = bytearray(good)
    middle = first_chunk.chunk_start_offset + first_chunk.chunk_length // 2
    corrupt[middle:middle + 16] = bytes(16)
    (folder / "corrupt.mcap").write_bytes(bytes(corrupt))
    (folder / "text.mcap").write_text("not a bag\n")
    with BagWriter(folder / "chatter") as bag:  # a bag of someone else's topics
        ch = bag.add_topic("/chatter", "std_msgs/msg/String")
        bag.write(ch, serialize_message(String(data="hello")), 1)
    with BagWriter(folder / "wrong_type") as bag:  # observation recorded as String
        ch = {t: bag.add_topic(t, "std_msgs/msg/String" if t.endswith("observation") else ty)
              for t, ty in (("/mpr/observation", F64), ("/mpr/joint_action", F64), ("/mpr/episode", STATUS))}
        bag.write(ch["/mpr/observation"], serialize_message(String(data="0,0")), 1)
    # a Float64MultiArray schema with other fields than the installed one
    wrong_schema = message_definition(F64).replace("float64[]         data", "float32[]         data")
    msgs = list(contract_messages(episodes[:3]))
    with BagWriter(folder / "wrong_schema") as bag:
        ch = {}
        for i, (t, ty, m) in enumerate(msgs):
            if t not in ch:
                ch[t] = bag.add_topic(t, ty, definition=wrong_schema if ty == F64 else None)
            bag.write(ch[t], serialize_message(m), i)
    write_ours(folder / "unlabelled", list(contract_messages(episodes[:3], label=lambda lab: "")))
    before = _digest(folder)

    found = load_episodes([folder], env="push", obs_labels=EGO_OBS_LABELS)
    assert [b.path.name for b in found.bags] == ["bare.mcap", "corrupt.mcap", "good"]
    bare, corrupt, good_bag = found.bags
    assert len(bare.episodes) == len(good_bag.episodes) == len(episodes)
    # the damaged first chunk costs its own episodes only, and the warning names its bytes
    assert 0 < len(corrupt.episodes) < len(episodes)
    (warning,) = corrupt.warnings
    chunk_end = first_chunk.chunk_start_offset + first_chunk.chunk_length
    assert f"bytes {first_chunk.chunk_start_offset}-{chunk_end} damaged (corrupt chunk record" in warning
    problems = {Path(p).name: m for p, m in found.failures}
    assert set(problems) == {"empty.mcap", "truncated.mcap", "text.mcap", "chatter", "wrong_type",
                             "wrong_schema", "unlabelled"}
    for name, message in problems.items():
        assert name in message, message  # each message names its file
    assert "empty file" in problems["empty.mcap"]
    assert "not an MCAP file" in problems["text.mcap"]
    assert "truncated chunk record" in problems["truncated.mcap"]
    assert "no namespace holds the mpr_ros topics" in problems["chatter"]
    assert "/chatter" in problems["chatter"]
    assert "has type std_msgs/msg/String" in problems["wrong_type"]
    assert "float32[] data" in problems["wrong_schema"] and "float64[] data" in problems["wrong_schema"]
    assert "no opponent label" in problems["unlabelled"]

    # the trainer uses the good bag, reports the others, and writes over nothing
    out = tmp_path / "out" / "phi.safetensors"
    lines = []
    fit_from_bags([folder], out, FitConfig(epochs=1), log=lines.append)
    assert sum(line.startswith("skipped bag") for line in lines) == len(problems)
    report = json.loads(out.with_suffix(".json").read_text())
    assert {Path(s["path"]).name for s in report["skipped"]} == set(problems)
    stamp = out.stat().st_mtime_ns
    with pytest.raises(ValueError, match="nothing is written over"):
        fit_from_bags([folder], out, FitConfig(epochs=1), log=lines.append)
    assert out.stat().st_mtime_ns == stamp
    assert _digest(folder) == before  # reading never changed a bag
    with pytest.raises(BagError, match="not an empty directory"):
        BagWriter(folder / "good")
    assert _digest(folder) == before


def test_sample_bags_train_and_hold_out_the_test_opponent(tmp_path):
    found = load_episodes([REPO / "bags"], env="push", obs_labels=EGO_OBS_LABELS)
    assert not found.failures, found.failures
    labels = {b.path.name: sorted({e.label for e in b.episodes}) for b in found.bags}
    assert labels == {"push_sampling": ["d=0.1", "d=0.3", "d=0.75", "d=1"], "push_test": ["d=0.5"]}
    assert sum(len(b.episodes) for b in found.bags) == 210
    assert all(b.recovery and all(r.complete for r in b.recovery) for b in found.bags)
    raw = deserialize_message(next(BagReader(SAMPLE_SAMPLING).messages(["/mpr/observation"])).data,
                              Float64MultiArray)
    assert raw.layout.dim[0].label.startswith("episode,step,")
    assert type_hash(F64) == BagReader(SAMPLE_SAMPLING).topics["/mpr/observation"].type_hash
    assert os.path.getsize(SAMPLE_SAMPLING / "push_sampling_0.mcap") < 1_000_000


def test_a_message_that_is_not_cdr_is_counted_and_dropped_and_its_bag_still_loads(tmp_path, episodes):
    """Bytes that do not decode (a cut joint action, a cut episode event) cost their own message only."""
    msgs = list(contract_messages(episodes[:3]))
    with BagWriter(tmp_path / "damaged") as bag:
        ch = {}
        for i, (t, ty, m) in enumerate(msgs):
            if t not in ch:
                ch[t] = bag.add_topic(t, ty, [STEP_QOS])
            raw = serialize_message(m)
            if i in (5, len(msgs) - 1):  # episode 0's joint_action of step 1, the last episode_end
                raw = raw[:9]
            bag.write(ch[t], raw, 1000 + i)
    found = load_episodes([tmp_path / "damaged"], env="push", obs_labels=EGO_OBS_LABELS)
    assert not found.failures
    (b,) = found.bags
    assert b.counters["rejected_bad_cdr"] == 2
    assert [e.label for e in b.episodes] == [lab for _, lab, *_ in episodes[1:2]]  # 0 lost a step, 2 its end


def test_topics_first_seen_in_later_chunks_load(tmp_path, episodes):
    """Chunks of about one message: joint_action's channel comes after the first observation's chunk, and the
    reader learns the observation labels from the bag (no obs_labels)."""
    bag = write_ours(tmp_path / "tiny_chunks", list(contract_messages(episodes[:3])), chunk_size=64)
    found = load_episodes([bag], env="push")
    assert not found.failures
    assert [e.label for e in found.episodes] == [lab for _, lab, *_ in episodes[:3]]
    assert found.bags[0].obs_labels == EGO_OBS_LABELS


def test_topics_come_from_the_summary_without_reading_the_messages(tmp_path, episodes):
    """A complete bag's topics (types, schemas, QoS, counts) are its summary's, the same as a full read finds;
    a file without a summary (its writer was killed) is read whole instead."""
    bag = write_ours(tmp_path / "whole", list(contract_messages(episodes[:3])), chunk_size=2048)
    from_summary = BagReader(bag)
    topics = from_summary.topics
    assert not from_summary.recovery  # no message was read to list the topics
    full = BagReader(bag)
    assert sum(1 for _ in full.messages()) == sum(t.message_count for t in topics.values())
    assert full.topics == topics and full.complete
    mcap_file = next(bag.glob("*.mcap"))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(mcap_file.read_bytes()[:mcap_file.stat().st_size // 2])
    killed = BagReader(cut)
    partial = killed.topics
    assert killed.recovery and not killed.complete and killed.recovery[0].problem
    assert 0 < sum(t.message_count for t in partial.values()) < sum(t.message_count for t in topics.values())


def test_episodes_are_assembled_in_publish_time_order_not_file_order(tmp_path, episodes):
    """A recorder writes what its executor takes, which across topics need not be the publish order. Here
    every episode event comes first in the file and every step message after them: in file order more
    episodes would wait for their steps than the assembler keeps (16); their publish times say the order."""
    msgs = list(contract_messages(episodes[:20]))
    events = [i for i, (t, _, _) in enumerate(msgs) if t.endswith("/episode")]
    steps = [i for i, (t, _, _) in enumerate(msgs) if not t.endswith("/episode")]
    with BagWriter(tmp_path / "events_first") as bag:
        ch = {}
        for pos, i in enumerate(events + steps):
            t, ty, m = msgs[i]
            if t not in ch:
                ch[t] = bag.add_topic(t, ty, [STEP_QOS])
            bag.write(ch[t], serialize_message(m), 1000 + pos, 500 + i)  # log: file order; publish: graph's
    found = load_episodes([tmp_path / "events_first"], env="push", obs_labels=EGO_OBS_LABELS)
    assert not found.failures
    (b,) = found.bags
    assert [e.label for e in b.episodes] == [lab for _, lab, *_ in episodes[:20]]
    assert "rejected" not in b.counters


def with_source(messages, source):
    """The messages, their episode events naming ``source`` (as a bridge's do)."""
    from diagnostic_msgs.msg import KeyValue
    for topic, type_name, msg in messages:
        if type_name == STATUS:
            msg.values.append(KeyValue(key="source", value=source))
        yield topic, type_name, msg


def test_a_fleet_bag_gives_each_namespaces_episodes_apart_and_refuses_two_sources_in_one(tmp_path,
                                                                                         episodes):
    """Two robots' namespaces in one bag, their messages interleaved and their episode ids the same: every
    episode of each, keyed by (namespace, episode); ``namespace`` still picks one. Two sources' events in
    one namespace (steps that cannot be told apart) keep the first source's episodes only."""
    robots = [list(with_source(contract_messages(episodes[:6], ns=ns), ns)) for ns in ("/robot1", "/robot2")]
    fleet = write_ours(tmp_path / "fleet", [m for pair in zip(*robots) for m in pair])
    found = load_episodes([fleet], env="push", obs_labels=EGO_OBS_LABELS)
    (b,) = found.bags
    assert b.namespaces == ("/robot1", "/robot2")
    assert b.sources == {"/robot1": "/robot1", "/robot2": "/robot2"}
    assert sorted((e.source, e.episode_id) for e in b.episodes) == [
        (ns, ep[0]) for ns in ("/robot1", "/robot2") for ep in episodes[:6]]
    for e in b.episodes:
        np.testing.assert_array_equal(e.obs, episodes[[ep[0] for ep in episodes].index(e.episode_id)][2]
                                      .astype(np.float32))
    assert "rejected" not in b.counters
    one = load_episodes([fleet], env="push", obs_labels=EGO_OBS_LABELS, namespace="/robot2").bags[0]
    assert {e.source for e in one.episodes} == {"/robot2"} and len(one.episodes) == 6
    # a recording from before events named a source: each namespace is its own source
    old = write_ours(tmp_path / "old_fleet",
                     [m for ns in ("/a", "/b") for m in contract_messages(episodes[:2], ns)])
    assert load_episodes([old], env="push").bags[0].sources == {"/a": "/a", "/b": "/b"}

    shared = write_ours(tmp_path / "shared",
                        list(with_source(contract_messages(episodes[:3]), "/mpr/bridge_a"))
                        + list(with_source(contract_messages(episodes[3:5]), "/mpr/bridge_b")))
    (s,) = load_episodes([shared], env="push", obs_labels=EGO_OBS_LABELS).bags
    assert [e.episode_id for e in s.episodes] == [ep[0] for ep in episodes[:3]]
    assert {e.source for e in s.episodes} == {"/mpr/bridge_a"}
    assert s.counters["rejected_shared_namespace"] == 4
