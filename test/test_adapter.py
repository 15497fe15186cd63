"""msg_bridge.adapter without a ROS graph: config checks and their messages, field paths, sampling (staleness,
windows, Bool and String episodes, discrete and continuous actions) and offline conversion = live sampling."""
import random
import sys
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from std_msgs.msg import Bool, Int32, String

from msg_bridge.adapter import (AdapterConfigError, CdrFields, MissingValue, Sampler, convert_bag, extract,
                                load_config, resolve_field, sample_messages)
from msg_bridge.bag import BagWriter, load_episodes
from msg_bridge.contract import parse_episode_event, unpack_step
from msg_bridge.errors import BagError
from mpr_ros.envs import env_spec
from mpr_ros.nodes.adapter_node import load

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tools"))
import push_robot  # noqa: E402

P = 100_000_000  # 10 Hz


def base(**over):
    config = {
        "env": "robot", "rate_hz": 10,
        "topics": {"/odom": "nav_msgs/msg/Odometry", "/cmd": "geometry_msgs/msg/Twist",
                   "/mode": "std_msgs/msg/Int32", "/ep": "std_msgs/msg/Bool"},
        "observation": ["/odom:pose.pose.position.x", {"label": "vx", "value": "/odom:twist.twist.linear.x"}],
        "ego_action": {"source": "/mode:data", "n": 3},
        "opponent_action": {"source": "/cmd:linear.x,angular.z", "low": -1.0, "high": 1.0},
        "episodes": {"topic": "/ep", "label": "walker", "episode_length": 10},
    }
    config.update(over)
    return config


def odom(x, vx=0.0):
    m = Odometry()
    m.pose.pose.position.x, m.twist.twist.linear.x = float(x), float(vx)
    return m


def twist(x, z=0.0):
    m = Twist()
    m.linear.x, m.angular.z = float(x), float(z)
    return m


def stream(steps, start=10, gap=None, topic_gap="/odom"):
    """Inputs half a period before each tick start..start+steps, an episode Bool around them."""
    out = [((start * P) - P // 2, "/ep", Bool(data=True))]
    for t in range(steps + 1):
        s = (start + t) * P - P // 2
        if not (gap and gap[0] <= t < gap[1] and topic_gap == "/odom"):
            out.append((s, "/odom", odom(t, 0.5 * t)))
        out += [(s, "/cmd", twist(0.1 * (t % 3), -0.2)), (s, "/mode", Int32(data=t % 3))]
    out.append(((start + steps + 1) * P - P // 2, "/ep", Bool(data=False)))
    return out


def contract(outputs):
    # messages compared as messages: their CDR bytes carry uninitialized alignment padding
    return [(o.role, o.stamp, o.msg) for o in outputs if o.role != "drop"]


# --- config checks ----------------------------------------------------------------------------

def test_field_path_that_does_not_exist_names_the_type_and_its_fields():
    with pytest.raises(AdapterConfigError, match=r"geometry_msgs/msg/Point has no field 'w'; its fields are "
                                                 r"x \(double\), y \(double\), z \(double\)"):
        load_config(base(observation=["/odom:pose.pose.position.w"]))


def test_non_numeric_field_and_arrays_are_refused_with_what_is_expected():
    with pytest.raises(AdapterConfigError, match=r"std_msgs/msg/Header.frame_id is string, not a number"):
        load_config(base(observation=["/odom:header.frame_id"]))
    with pytest.raises(AdapterConfigError, match=r"is an array \(double\[36\]\); pick one value"):
        load_config(base(observation=["/odom:pose.covariance"]))
    with pytest.raises(AdapterConfigError, match=r"holds 36 values; index 36 is out of range"):
        load_config(base(observation=["/odom:pose.covariance[36]"]))
    c = load_config(base(observation=["/odom:pose.covariance[35]"]))
    m = odom(0)
    m.pose.covariance[35] = 7.0
    assert c.observation[0].evaluate({"/odom": extract([c.observation[0].terms[0][1]], m)}) == 7.0


def test_unknown_type_and_unlisted_topic():
    with pytest.raises(AdapterConfigError, match=r"topics: /odom: message type nav_msgs/msg/Odometer is not "
                                                 r"installed"):
        load_config(base(topics={"/odom": "nav_msgs/msg/Odometer"}))
    with pytest.raises(AdapterConfigError, match=r"topic /imu is not listed under 'topics'"):
        load_config(base(observation=["/imu:linear_acceleration.x"]))


def test_env_description_is_enforced():
    push_map = load_config(REPO / "config" / "push_robot.yaml", env_spec("push"))
    assert push_map.obs_labels == env_spec("push").obs_labels
    assert push_map.joint_action_labels == ("ego_action", "opponent_action")
    with pytest.raises(AdapterConfigError, match=r"env 'push' observes 6 values"):
        load_config(base(env="push"), env_spec("push"))
    with pytest.raises(AdapterConfigError, match=r"env 'push' has discrete opponent actions"):
        load_config(base(env="push", observation=[f"/odom:pose.pose.position.x + {i}" for i in range(6)],
                         ego_action={"source": "/mode:data"}), env_spec("push"))


def test_a_config_error_is_one_line_from_the_node_loader(tmp_path):
    path = tmp_path / "map.yaml"
    path.write_text("env: push\nrate_hz: 10\n")
    with pytest.raises(AdapterConfigError, match="lacks topics, observation, ego_action"):
        load(str(path))


def test_expressions():
    value = "2*/odom:pose.pose.position.x - /odom:twist.twist.linear.x + 0.5"
    c = load_config(base(observation=[{"label": "d", "value": value}]))
    refs = [ref for _, ref in c.observation[0].terms]
    assert c.observation[0].evaluate({"/odom": extract(refs, odom(3.0, 1.0))}) == 2 * 3.0 - 1.0 + 0.5
    with pytest.raises(AdapterConfigError, match="expected ' \\+ ' or ' - ' between terms"):
        load_config(base(observation=["/odom:pose.pose.position.x /odom:twist.twist.linear.x"]))


def test_fields_from_cdr_bytes_equal_rclpys_deserialization():
    """CdrFields against rclpy's own (de)serialization, on types with strings, fixed arrays, sequences of
    numbers and of messages before and around the fields read."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState, LaserScan
    from geometry_msgs.msg import Point32, PolygonStamped

    rng = np.random.default_rng(0)
    cases = []
    for n in range(4):
        m = odom(rng.normal(), rng.normal())
        m.header.frame_id, m.child_frame_id = "f" * n, "child" * (3 - n)
        m.pose.covariance = rng.normal(size=36).tolist()
        m.twist.twist.angular.z = rng.normal()
        paths = ["pose.pose.position.x", "pose.covariance[7]", "twist.twist.linear.x",
                 "twist.twist.angular.z"]
        cases.append(("nav_msgs/msg/Odometry", m, paths))
        scan = LaserScan(ranges=rng.normal(size=5 + n).astype(np.float32).tolist(), angle_min=0.5)
        scan.header.frame_id = "laser" * n
        cases.append(("sensor_msgs/msg/LaserScan", scan, ["angle_min", "ranges[4]", "range_max"]))
        names = ["a" * (i + 1) for i in range(n + 1)]
        joints = JointState(name=names, position=rng.normal(size=n + 1).tolist(),
                            velocity=rng.normal(size=n + 1).tolist())
        cases.append(("sensor_msgs/msg/JointState", joints, [f"velocity[{n}]", "position[0]"]))
        poly = PolygonStamped()
        poly.polygon.points = [Point32(x=float(i), y=float(rng.normal())) for i in range(n + 1)]
        cases.append(("geometry_msgs/msg/PolygonStamped", poly, [f"polygon.points[{n}].y"]))
    for kind, msg, paths in cases:
        refs = [resolve_field("/t", kind, p) for p in paths]
        data = serialize_message(msg)
        expected = extract(refs, deserialize_message(data, type(msg)))
        assert CdrFields(kind, paths)(data) == expected, (kind, paths)
    with pytest.raises(MissingValue, match="a sequence shorter than the index"):
        CdrFields("sensor_msgs/msg/LaserScan", ["ranges[9]"])(serialize_message(LaserScan(ranges=[1.0])))


# --- sampling ---------------------------------------------------------------------------------

def test_bool_episode_discrete_int_and_continuous_actions():
    c = load_config(base())
    out, counters = sample_messages(c, stream(4))
    events = [parse_episode_event(o.msg) for o in out if o.role == "episode"]
    assert [(e["kind"], e["episode"], e["opponent"]) for e in events] == [
        ("episode_start", 0, "walker"), ("episode_end", 0, "walker")]
    assert events[1]["steps"] == 4 and events[1]["status"] == "complete"
    obs = [unpack_step(o.msg, ("odom_pose_pose_position_x", "vx")) for o in out if o.role == "observation"]
    assert [(s.step, *s.values) for s in obs] == [(t, t, 0.5 * t) for t in range(5)]
    joint = [unpack_step(o.msg).values.tolist() for o in out if o.role == "joint_action"]
    assert joint == [[t % 3, 0.1 * (t % 3), -0.2] for t in range(4)]
    assert counters["dropped"] == 0


def test_stale_input_is_a_counted_drop_and_nothing_is_invented():
    c = load_config(base())
    out, counters = sample_messages(c, stream(8, gap=(3, 6)))
    # odom of sample 2 is the last before the gap: at tick 3 it is 1.5 periods old (still the latest value
    # within 2 periods), at tick 4 2.5: that sample is dropped and the episode aborted
    drops = [o for o in out if o.role == "drop"]
    assert [o.reason for o in drops] == ["stale"] and "/odom: last message 0.250 s old" in drops[0].text
    assert counters["dropped_stale"] == 1
    steps = [unpack_step(o.msg).step for o in out if o.role == "observation"]
    assert steps == [0, 1, 2, 3]
    end = [parse_episode_event(o.msg) for o in out if o.role == "episode"][-1]
    assert end["status"] == "aborted"


def test_a_bad_action_is_a_drop():
    c = load_config(base())
    msgs = stream(3)
    msgs.append((11 * P - P // 2 + 1, "/cmd", twist(3.0)))  # outside [-1, 1] for sample 1
    out, counters = sample_messages(c, msgs)
    assert counters["dropped_bad_action"] == 1
    assert [o.text for o in out if o.role == "drop"][0].endswith("outside [-1, 1]; the episode is aborted")


def test_continuous_bounds_per_field():
    c = load_config(base(opponent_action={"source": "/cmd:linear.x,angular.z", "low": [0.0, -1.0],
                                          "high": [0.5, 1.0]}))
    assert c.opponent_action.bounds_text() == "[0, 0.5] x [-1, 1]"
    values, why = c.opponent_action.read({"/cmd": extract(c.opponent_action.refs, twist(0.8, 0.0))})
    assert values is None and why.endswith("outside [0, 0.5] x [-1, 1]")
    with pytest.raises(AdapterConfigError, match=r"need bounds low < high, each one number or a list of one "
                                                 r"per field \(2\)"):
        load_config(base(opponent_action={"source": "/cmd:linear.x,angular.z", "low": [0.0], "high": 1.0}))


def test_string_episodes_with_labels_and_windows():
    c = load_config(base(topics={**base()["topics"], "/ep": "std_msgs/msg/String"}))
    msgs = [(s, t, String(data="start:fast") if (t == "/ep" and m.data) else String(data="end")
             if t == "/ep" else m) for s, t, m in stream(3)]
    out, _ = sample_messages(c, msgs)
    assert [parse_episode_event(o.msg)["opponent"] for o in out if o.role == "episode"] == ["fast", "fast"]
    bad = [(s, t, String(data="go") if t == "/ep" else m) for s, t, m in stream(3)]
    out, counters = sample_messages(c, bad)
    assert counters["dropped_bad_episode_event"] == 2 and not [o for o in out if o.role == "observation"]
    windows = load_config(base(episodes={"window": 3, "label": "w"}))
    out, _ = sample_messages(windows, stream(8))
    ends = [parse_episode_event(o.msg) for o in out if o.role == "episode" and o.msg.name == "episode_end"]
    assert [(e["episode"], e["steps"], e["status"]) for e in ends] == [(0, 2, "complete"), (1, 2, "complete"),
                                                                       (2, 2, "complete")]


def test_offline_equals_live_sampling_whatever_the_timer_jitter():
    c = load_config(base())
    msgs = sorted(stream(9, gap=(4, 7)) + stream(5, start=25), key=lambda m: m[0])
    offline, _ = sample_messages(c, msgs)
    rng = random.Random(0)
    live = Sampler(c)
    got = []
    now = msgs[0][0] - P
    for stamp, topic, msg in msgs:
        while now + P < stamp:  # the timer: late by up to 1.5 periods at each wake-up
            now += int(P * rng.uniform(0.2, 1.5))
            got += live.advance(min(now, stamp - 1))
        got += live.receive(topic, msg, stamp)
    got += live.advance(msgs[-1][0] + P)
    assert contract(got) == contract(offline) and len(contract(offline)) == 24


def test_convert_bag_gives_pushs_own_episodes(tmp_path):
    played = push_robot.play(6, seed=3)
    push_robot.write_bag(push_robot.typed_messages(played, P, push_robot.BAG_START_NS), tmp_path / "typed")
    config, spec = load(str(REPO / "config" / "push_robot.yaml"))
    report = convert_bag(config, tmp_path / "typed", tmp_path / "contract")
    assert report["drops"] == {} and report["counters"]["episodes_complete"] == 6
    found = load_episodes([tmp_path / "contract"], env="push", obs_labels=spec.obs_labels)
    assert not found.failures
    episodes = sorted(found.episodes, key=lambda e: e.episode_id)
    for e, p in zip(episodes, played):
        assert e.label == p.label
        np.testing.assert_allclose(e.obs, p.ego_obs, atol=1e-6)
        assert e.actions.tolist() == p.ego_actions.tolist()
        assert e.opponent_actions.tolist() == p.opponent_actions.tolist()


def test_convert_refuses_a_topic_of_another_type(tmp_path):
    with BagWriter(tmp_path / "typed") as w:
        ch = w.add_topic("/odom", "geometry_msgs/msg/Twist")
        w.write_message(ch, Twist(), log_time=1, publish_time=1)
    with pytest.raises(BagError, match=r"topic /odom has type geometry_msgs/msg/Twist, the config expects "
                                       r"nav_msgs/msg/Odometry"):
        convert_bag(load_config(base()), tmp_path / "typed", tmp_path / "out")


def test_convert_command_and_its_one_line_error(tmp_path, capsys):
    from mpr_ros.nodes.adapter_node import main

    played = push_robot.play(2, seed=5)
    push_robot.write_bag(push_robot.typed_messages(played, P, push_robot.BAG_START_NS), tmp_path / "typed")
    config = str(REPO / "config" / "push_robot.yaml")
    assert main(["convert", "--config", config, str(tmp_path / "typed"), str(tmp_path / "out")]) == 0
    assert '"episodes_complete": 2' in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    text = (REPO / "config" / "push_robot.yaml").read_text()
    bad.write_text(text.replace("twist.twist.linear.y", "twist.twist.linear.w"))
    assert main(["convert", "--config", str(bad), str(tmp_path / "typed"), str(tmp_path / "out2")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "geometry_msgs/msg/Vector3 has no field 'w'; its fields are x (double)" in err[0]
