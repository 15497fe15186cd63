"""Push played by two "robots": each agent's state as nav_msgs/Odometry, its actions as geometry_msgs/Twist.

The episodes are Push's own (mpr_ros.envs.push: PushBatch, a Defender of threshold d drawn uniformly from the
training set per episode, a uniformly random attacker as bags/push_sampling's ``--epsilon 1``), published as
a robot would publish them:

    /robot/odom, /other/odom      nav_msgs/Odometry: pose.pose.position.{x,y}, twist.twist.linear.{x,y} of the
                                  attacker / the defender (frame 'target': the target at the origin)
    /robot/cmd_vel, /other/cmd_vel geometry_msgs/Twist: linear.{x,y} = the unit force direction of the Push
                                  action (none (0,0), -x (-1,0), +x (1,0), -y (0,-1), +y (0,1))
    /robot/reward                 std_msgs/Float64: the attacker's reward of the step just taken
    /robot/opponent               std_msgs/String: the opponent's label (d=0.3), before each episode begins
    /robot/episode                std_msgs/Bool: true as an episode begins, false one period after it ends

Time line at ``rate_hz`` (period P): sample t of an episode (state o_t, then the commands a_t taken at o_t,
and the reward of step t-1) is published at (k0 + t - 0.9) P, a tenth of a period after the adapter's tick
before its own tick (k0 + t) P, so that live it may be up to 0.9 periods late; an episode of T steps takes
T + 2 periods (T + 1 samples and a period for its end event).
config/push_robot.yaml maps these topics back to Push's observation and joint actions.

    python tools/push_robot.py bag --episodes 200 --seed 1 --out /tmp/push_typed       # a typed bag
    python tools/push_robot.py live --episodes 3 --rate-hz 20                           # over ROS 2
    python tools/push_robot.py live --episodes 3 --stall 1     # episode 1: /other/odom silent for 4 periods

``bag`` writes the messages with msg_bridge.bag.BagWriter, stamped (log and publish time) on that time line
from a fixed start; ``live`` publishes them at those times of the system clock (the one the adapter's node
clock reads).
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mpr_ros.envs import push  # noqa: E402

TOPICS = {
    "/robot/odom": "nav_msgs/msg/Odometry", "/other/odom": "nav_msgs/msg/Odometry",
    "/robot/cmd_vel": "geometry_msgs/msg/Twist", "/other/cmd_vel": "geometry_msgs/msg/Twist",
    "/robot/reward": "std_msgs/msg/Float64", "/robot/episode": "std_msgs/msg/Bool",
    "/robot/opponent": "std_msgs/msg/String",
}
BAG_START_NS = 1_700_000_000 * 10 ** 9
"""Where a typed bag's time line starts (a grid tick of every rate that divides a second)."""
STALL_FROM, STALL_PERIODS = 5, 4
"""--stall: /other/odom is not published for samples 5..8 of that episode."""


@dataclass
class Played:
    """One Push episode as played: states o_0..o_T, actions, rewards and the ego's observations."""

    label: str
    pos: np.ndarray
    """(T + 1, 2, 2) attacker, defender positions."""
    vel: np.ndarray
    ego_actions: np.ndarray
    """(T,) int."""
    opponent_actions: np.ndarray
    rewards: np.ndarray
    ego_obs: np.ndarray
    """(T + 1, 6) float32, Push's ego observations."""


def play(episodes: int, seed: int) -> list[Played]:
    """``episodes`` Push episodes against the training defenders (drawn uniformly), uniformly random ego."""
    seeds = np.random.SeedSequence(int(seed)).spawn(3)
    batch = push.PushBatch(1, push.PushConfig(), seed=int(seeds[0].generate_state(1)[0]))
    opponent_rng, ego_rng = np.random.default_rng(seeds[1]), np.random.default_rng(seeds[2])
    defenders = [push.Defender(d) for d in push.TRAIN_THRESHOLDS]
    out = []
    for _ in range(episodes):
        defender = defenders[int(opponent_rng.integers(len(defenders)))]
        ego, opp = batch.reset()
        pos, vel, obs, a_s, b_s, rewards = [batch.pos[0].copy()], [batch.vel[0].copy()], [ego[0]], [], [], []
        done = False
        while not done:
            a = int(ego_rng.integers(push.NUM_ACTIONS))
            b = int(defender.act(opp)[0])
            ego, opp, reward, done = batch.step(np.array([a]), np.array([b]))
            pos.append(batch.pos[0].copy())
            vel.append(batch.vel[0].copy())
            obs.append(ego[0])
            a_s.append(a)
            b_s.append(b)
            rewards.append(float(reward[0]))
        out.append(Played(defender.label, np.stack(pos), np.stack(vel), np.array(a_s), np.array(b_s),
                          np.array(rewards), np.stack(obs)))
    return out


def _odom(pos, vel):
    from nav_msgs.msg import Odometry

    msg = Odometry()
    msg.header.frame_id = "target"
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(pos[0]), float(pos[1])
    msg.pose.pose.orientation.w = 1.0
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = float(vel[0]), float(vel[1])
    return msg


def _twist(action: int):
    from geometry_msgs.msg import Twist

    msg = Twist()
    msg.linear.x, msg.linear.y = (float(v) for v in push.ACTION_DIRECTIONS[action])
    return msg


def typed_messages(played: list[Played], period_ns: int, start_ns: int, stall: int | None = None,
                   stamp_header: bool = False) -> list[tuple[int, str, object]]:
    """(stamp ns, topic, rclpy message) of the episodes on the module's time line from ``start_ns`` (a grid
    tick); ``stall``: the episode whose /other/odom goes silent for samples 5..8."""
    from std_msgs.msg import Bool, Float64, String

    out = []
    k = start_ns // period_ns
    # a tenth of a period after the previous tick: live, a message may be up to 0.9 periods late and still
    # be the latest one at its own tick
    lead = period_ns - period_ns // 10
    for i, ep in enumerate(played):
        steps = len(ep.ego_actions)
        for t in range(steps + 1):
            stamp = (k + t) * period_ns - lead
            if t == 0:
                out += [(stamp, "/robot/opponent", String(data=ep.label)),
                        (stamp, "/robot/episode", Bool(data=True))]
            robot, other = _odom(ep.pos[t, 0], ep.vel[t, 0]), _odom(ep.pos[t, 1], ep.vel[t, 1])
            if stamp_header:
                for msg in (robot, other):
                    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10 ** 9)
            out.append((stamp, "/robot/odom", robot))
            if not (i == stall and STALL_FROM <= t < STALL_FROM + STALL_PERIODS):
                out.append((stamp, "/other/odom", other))
            if t >= 1:
                out.append((stamp, "/robot/reward", Float64(data=float(ep.rewards[t - 1]))))
            if t < steps:
                out += [(stamp, "/robot/cmd_vel", _twist(ep.ego_actions[t])),
                        (stamp, "/other/cmd_vel", _twist(ep.opponent_actions[t]))]
        out.append(((k + steps + 1) * period_ns - lead, "/robot/episode", Bool(data=False)))
        k += steps + 2
    return out


def write_bag(messages, out: Path) -> Path:
    from msg_bridge.bag import BagWriter

    with BagWriter(out) as writer:
        channels = {topic: writer.add_topic(topic, kind) for topic, kind in TOPICS.items()}
        for stamp, topic, msg in messages:
            writer.write_message(channels[topic], msg, log_time=stamp, publish_time=stamp)
    return out


def publish_live(played: list[Played], period_ns: int, stall: int | None, lead_s: float,
                 wait_s: float) -> None:
    """Publish the episodes on a time line of the system clock's grid (each message just after a tick),
    starting ``lead_s`` after every topic has a subscriber (or ``wait_s`` passed)."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from msg_bridge.bag.schema import message_class

    rclpy.init()
    node = rclpy.create_node("push_robot")
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {topic: node.create_publisher(message_class(kind), topic, qos) for topic, kind in TOPICS.items()}
    try:
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and not all(p.get_subscription_count() for p in pubs.values()):
            time.sleep(0.05)
        start = (time.time_ns() // period_ns + int(lead_s * 1e9 / period_ns) + 1) * period_ns
        for stamp, topic, msg in typed_messages(played, period_ns, start, stall, stamp_header=True):
            delay = (stamp - time.time_ns()) / 1e9
            if delay > 0:
                time.sleep(delay)
            pubs[topic].publish(msg)
        time.sleep(0.5)  # the last messages' delivery
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mode", choices=("bag", "live"))
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rate-hz", type=float, default=10.0, help="samples per second (Push's dt: 10)")
    ap.add_argument("--out", type=Path, help="bag: the typed bag to write (must not exist)")
    ap.add_argument("--stall", type=int, default=None, help="the episode whose /other/odom pauses")
    ap.add_argument("--lead", type=float, default=0.5, help="live: seconds between discovery and the first "
                                                            "message")
    ap.add_argument("--wait", type=float, default=30.0, help="live: seconds to wait for subscribers")
    args = ap.parse_args(argv)
    if args.episodes < 1 or not args.rate_hz > 0:
        ap.error("--episodes must be >= 1 and --rate-hz > 0")
    period = int(round(1e9 / args.rate_hz))
    played = play(args.episodes, args.seed)
    if args.mode == "bag":
        if args.out is None:
            ap.error("bag needs --out")
        write_bag(typed_messages(played, period, BAG_START_NS, args.stall), args.out)
        print(f"wrote {args.out}: {args.episodes} episodes, seed {args.seed}")
        return 0
    publish_live(played, period, args.stall, args.lead, args.wait)
    return 0


if __name__ == "__main__":
    sys.exit(main())
