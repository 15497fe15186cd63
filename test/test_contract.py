"""msg_bridge.contract round trips and rejections: plain pytest, messages built as data, no rclpy.init()."""
import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout, String

from msg_bridge import (BridgeError, CheckpointAnnouncement, ContractError, checkpoint_announcement,
                        checkpoint_data, counters_status, episode_event, nearest_opponent_status, pack_step,
                        pack_step_cdr,
                        parse_checkpoint_announcement, parse_checkpoint_data, parse_counters,
                        parse_episode_event, parse_nearest_opponent, unpack_step, unpack_step_cdr)
from msg_bridge.qos import EVENT_QOS, LATCHED_QOS, STEP_QOS, TOPIC_QOS
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

OBS = ("target_dx", "target_dy", "defender_dx", "defender_dy", "vel_x", "vel_y")


def test_step_round_trip_is_exact():
    values = np.random.default_rng(0).normal(size=6).astype(np.float32)
    msg = pack_step(3, 17, OBS, values)
    assert list(msg.data[:2]) == [3.0, 17.0]
    dim = msg.layout.dim[0]
    assert dim.label == "episode,step," + ",".join(OBS) and dim.size == 8 and dim.stride == 8
    assert msg.layout.data_offset == 0
    out = unpack_step(msg, OBS)
    assert (out.episode, out.step, out.labels) == (3, 17, OBS)
    assert out.key == (3, 17)
    np.testing.assert_array_equal(out.values.astype(np.float32), values)  # f32 -> f64 -> f32: exact
    assert not out.values.flags.writeable


def test_large_ids_survive():
    msg = pack_step(2 ** 53 - 1, 0, ("reward",), [1.5])
    assert unpack_step(msg).episode == 2 ** 53 - 1


def _raw(data, label="episode,step,a,b", size=None):
    n = len(data) if size is None else size
    dim = MultiArrayDimension(label=label, size=n, stride=n)
    return Float64MultiArray(layout=MultiArrayLayout(dim=[dim]),
                             data=list(data))


REJECTED = [
    (_raw([0, 1, 2.0, 3.0, 4.0], size=4), "wrong_length"),
    (_raw([0, 1, 2.0]), "bad_layout"),
    (_raw([0, 1, float("nan"), 3.0]), "non_finite"),
    (_raw([0, 1, float("inf"), 3.0]), "non_finite"),
    (_raw([0.5, 1, 2.0, 3.0]), "bad_id"),
    (_raw([-1, 1, 2.0, 3.0]), "bad_id"),
    (_raw([0, float("nan"), 2.0, 3.0]), "bad_id"),
    (_raw([0, 1, 2.0, 3.0], label="step,episode,a,b"), "bad_layout"),
    (Float64MultiArray(data=[0.0, 1.0]), "bad_layout"),
]


@pytest.mark.parametrize("msg,reason", REJECTED)
def test_unpack_rejects(msg, reason):
    with pytest.raises(ContractError) as err:
        unpack_step(msg)
    assert err.value.reason == reason
    assert isinstance(err.value, BridgeError)


def test_unpack_checks_expected_labels():
    msg = pack_step(0, 0, OBS[:5], np.zeros(5))
    with pytest.raises(ContractError, match="expected labels") as err:
        unpack_step(msg, OBS)
    assert err.value.reason == "wrong_labels"


def _outcome(unpack, arg):
    """What an unpack gives: (episode, step, labels, values) or the ContractError's reason and text."""
    try:
        s = unpack(arg, None)
    except ContractError as e:
        return ("error", e.reason, str(e))
    return (s.episode, s.step, s.labels, s.values.tolist(), s.values.flags.writeable)


def _cdr_cases():
    """Messages of every shape unpack_step meets: valid ones of many lengths and labels, each rejection, an
    empty layout, two dimensions, odd label lengths (the CDR padding after a string), empty data."""
    rng = np.random.default_rng(0)
    cases = [pack_step(int(rng.integers(0, 2 ** 40)), int(rng.integers(0, 1000)),
                       tuple(f"v{j}" + "x" * int(rng.integers(0, 5)) for j in range(n)), rng.normal(size=n))
             for n in list(range(1, 12)) + [32, 40] for _ in range(4)]
    cases += [m for m, _ in REJECTED]
    two = MultiArrayDimension(label="episode,step,a", size=3, stride=3)
    cases += [Float64MultiArray(layout=MultiArrayLayout(dim=[two, two]), data=[0.0, 1.0, 2.0]),
              Float64MultiArray(layout=MultiArrayLayout(dim=[two], data_offset=1), data=[0.0, 1.0, 2.0]),
              Float64MultiArray(), pack_step(2 ** 53 - 1, 0, ("reward",), [1.5])]
    return cases


def test_unpack_step_cdr_agrees_with_rclpy_deserialization_and_unpack_step():
    outcomes = []
    for msg in _cdr_cases():
        raw = serialize_message(msg)
        outcomes.append(_outcome(unpack_step_cdr, raw))
        assert outcomes[-1] == _outcome(unpack_step, deserialize_message(raw, Float64MultiArray))
    assert sum(o[0] != "error" for o in outcomes) == 53  # the valid ones decode; the rest agree on why not


def test_unpack_step_cdr_checks_expected_labels_like_unpack_step():
    raw = serialize_message(pack_step(0, 0, OBS[:5], np.zeros(5)))
    with pytest.raises(ContractError, match="expected labels") as err:
        unpack_step_cdr(raw, OBS)
    assert err.value.reason == "wrong_labels"
    assert unpack_step_cdr(raw, OBS[:5]).labels == OBS[:5]


@pytest.mark.parametrize("cut", [0, 3, 4, 7, 9, 30, -9, -1])
def test_unpack_step_cdr_rejects_bytes_that_are_not_a_message(cut):
    raw = serialize_message(pack_step(1, 2, OBS, np.arange(6.0)))
    with pytest.raises(ContractError) as err:
        unpack_step_cdr(raw[:cut])
    assert err.value.reason == "bad_cdr"


def test_unpack_step_cdr_rejects_big_endian_and_garbage():
    raw = serialize_message(pack_step(1, 2, OBS, np.arange(6.0)))
    for bad in (b"\x00\x00\x00\x00" + raw[4:], b"", b"\x00\x01\x00\x00" + b"\xff" * 40):
        with pytest.raises(ContractError) as err:
            unpack_step_cdr(bad)
        assert err.value.reason == "bad_cdr"


@pytest.mark.parametrize("args", [
    (0, 0, ("a", "b"), [1.0]), (0, 0, ("a",), [math.nan]), (-1, 0, ("a",), [1.0]), (0, 1.5, ("a",), [1.0]),
    (0, 0, ("a,b",), [1.0]), (0, 0, ("a", "a"), [1.0, 2.0]), (0, 0, ("step",), [1.0]),
    (True, 0, ("a",), [1.0]),
])
def test_pack_rejects(args):
    with pytest.raises(ContractError) as typed:
        pack_step(*args)
    with pytest.raises(ContractError) as raw:
        pack_step_cdr(*args)
    assert raw.value.reason == typed.value.reason


@pytest.mark.parametrize("seed", range(5))
def test_pack_step_cdr_is_rclpy_serialization_of_pack_step(seed):
    """Every label length (the layout label's padding), every value count, ids up to 2**53 - 1: the bytes
    deserialize to pack_step's message and are as long as rclpy's (which leaves its padding bytes
    unset, so the two are compared as messages, not byte for byte)."""
    rng = np.random.default_rng(seed)
    for _ in range(60):
        n = int(rng.integers(1, 40))
        labels = tuple(f"{'x' * int(rng.integers(1, 9))}{i}" for i in range(n))
        values = rng.normal(size=n) * 10.0 ** rng.integers(-300, 300)
        episode, step = int(rng.integers(0, 2 ** 53)), int(rng.integers(0, 10 ** 6))
        typed = pack_step(episode, step, labels, values)
        raw = pack_step_cdr(episode, step, labels, values)
        assert len(raw) == len(serialize_message(typed))
        assert deserialize_message(raw, Float64MultiArray) == typed
        back = unpack_step_cdr(raw, labels)
        assert back.key == (episode, step) and np.array_equal(back.values, values)


def test_episode_events_round_trip():
    start = episode_event("episode_start", 4, "d=0.5", "push", 25)
    assert start.name == "episode_start"
    assert parse_episode_event(start) == {"kind": "episode_start", "episode": 4, "opponent": "d=0.5",
                                          "env": "push", "episode_length": 25, "source": ""}
    ret = -7.123456789012345
    end = episode_event("episode_end", 4, "d=0.5", "push", 25, ret=ret, steps=25)
    parsed = parse_episode_event(end)
    assert parsed["return"] == ret and parsed["steps"] == 25 and parsed["status"] == "complete"
    aborted = episode_event("episode_end", 5, "d=0.5", "push", 25, ret=1.0, steps=3, status="aborted")
    assert parse_episode_event(aborted)["status"] == "aborted" and aborted.level == DiagnosticStatus.WARN


def test_episode_events_name_their_source_and_events_without_one_still_parse():
    for kind, extra in (("episode_start", {}), ("episode_end", dict(ret=1.5, steps=25))):
        msg = episode_event(kind, 4, "d=0.5", "push", 25, source="/robot2", **extra)
        assert {kv.key: kv.value for kv in msg.values}["source"] == "/robot2"
        assert parse_episode_event(msg)["source"] == "/robot2"
        # what a bridge from before the source value wrote: the same values less source
        old = DiagnosticStatus(name=kind, values=[kv for kv in msg.values if kv.key != "source"])
        assert parse_episode_event(old)["source"] == ""
        assert {k: v for k, v in parse_episode_event(old).items() if k != "source"} == \
            {k: v for k, v in parse_episode_event(msg).items() if k != "source"}


@pytest.mark.parametrize("msg", [
    DiagnosticStatus(name="episode_middle"),
    DiagnosticStatus(name="episode_start", values=[KeyValue(key="episode", value="x")]),
    DiagnosticStatus(name="episode_start", values=[KeyValue(key="episode", value="1")]),
    DiagnosticStatus(name="episode_end", values=[KeyValue(key=k, value=v) for k, v in
                                                 dict(episode="1", episode_length="25", opponent="d=1",
                                                      env="push").items()]),
])
def test_bad_episode_events(msg):
    with pytest.raises(ContractError) as err:
        parse_episode_event(msg)
    assert err.value.reason == "bad_event"


def test_episode_end_needs_return():
    with pytest.raises(ContractError):
        episode_event("episode_end", 0, "d=1", "push", 25)


def test_nearest_opponent_round_trip():
    msg = nearest_opponent_status(2, 20, "d=0.3", 0.0071234, False)
    assert msg.name == "nearest_opponent" and msg.message == "d=0.3"
    r = parse_nearest_opponent(msg)
    assert (r.episode, r.step, r.opponent, r.distance, r.novel) == (2, 20, "d=0.3", 0.0071234, False)
    novel = nearest_opponent_status(2, 21, "d=1", 0.5, True)
    assert novel.message == "unknown" and parse_nearest_opponent(novel).readout == "unknown"
    assert {kv.key for kv in novel.values} == {"episode", "step", "opponent", "distance", "novel"}
    with pytest.raises(ContractError):
        nearest_opponent_status(0, 0, "d=1", math.nan, False)


def test_checkpoint_and_counters():
    path = "/tmp/a.safetensors"
    digest = "ab" * 32
    assert parse_checkpoint_announcement(checkpoint_announcement(path, digest)) == \
        CheckpointAnnouncement(path, digest)
    # a bare path, as published by hand: an announcement without a hash
    assert parse_checkpoint_announcement(String(data=path)) == CheckpointAnnouncement(path, None)
    with pytest.raises(ContractError):
        checkpoint_announcement("relative.safetensors", digest)
    with pytest.raises(ContractError):
        checkpoint_announcement(path, "not-a-digest")
    for bad in ("", "relative.safetensors", '{"path": "relative", "sha256": "' + digest + '"}',
                '{"path": "/a", "sha256": "AB"}', '{"path": "/a"}'):
        with pytest.raises(ContractError):
            parse_checkpoint_announcement(String(data=bad))
    status = counters_status("/mpr/encoder_node", {"rejected": 2, "rejected_nan": 2},
                             extra={"checkpoint": "/x"})
    assert parse_counters(status) == {"rejected": 2, "rejected_nan": 2, "checkpoint": "/x"}


def test_checkpoint_data_carries_bytes_and_their_hash_and_refuses_altered_bytes():
    import hashlib
    data = bytes(range(256)) * 10
    msg, digest = checkpoint_data(data)
    assert digest == hashlib.sha256(data).hexdigest()
    # through the wire format, as a robot receives it
    received = deserialize_message(serialize_message(msg), type(msg))
    assert parse_checkpoint_data(received) == (data, digest)
    forged, _ = checkpoint_data(data[:-1] + b"\x00")
    forged.layout.dim[0].label = digest  # altered bytes under the original's hash
    with pytest.raises(ContractError) as err:
        parse_checkpoint_data(forged)
    assert err.value.reason == "bad_hash"


def test_qos_profiles():
    assert STEP_QOS.depth == 1000 and STEP_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert EVENT_QOS.depth == 1000 and EVENT_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert LATCHED_QOS.depth == 1 and LATCHED_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert TOPIC_QOS["checkpoint"] is LATCHED_QOS and TOPIC_QOS["observation"] is STEP_QOS
    assert TOPIC_QOS["checkpoint_data"] is LATCHED_QOS
