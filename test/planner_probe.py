"""A downstream planner, as a separate process: reads representation and nearest_opponent, writes what it got.

Run by test/test_graph.py: ``python test/planner_probe.py OUT.json EPISODES --ros-args -r __ns:=/mpr``.
It exits after EPISODES episode_end events (or on SIGINT/SIGTERM) and writes one JSON object:
representations [[episode, step, labels, n_values]], nearest [[episode, step, message, opponent, distance,
novel]], episode_ends.
"""
import json
import sys

import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from msg_bridge.contract import parse_episode_event, parse_nearest_opponent, unpack_step
from msg_bridge.qos import EVENT_QOS, STEP_QOS


class PlannerProbe(Node):
    def __init__(self, episodes):
        super().__init__("planner_probe")
        self.episodes = episodes
        self.reps, self.nearest, self.ends = [], [], []
        self.inputs = [
            self.create_subscription(Float64MultiArray, "representation", self.on_rep, STEP_QOS),
            self.create_subscription(DiagnosticStatus, "nearest_opponent", self.on_near, STEP_QOS)]
        self.observations = 0
        self.listening = False

    def listen_when_matched(self) -> None:
        """Subscribe to episode and observation, which the bridge counts before it starts (min_subscribers),
        only once the encoder's representation and nearest_opponent publishers are matched: a subscription
        that matches late misses the first messages of a reliable, volatile topic."""
        if self.listening or any(sub.get_publisher_count() < 1 for sub in self.inputs):
            return
        self.listening = True
        self.create_subscription(DiagnosticStatus, "episode", self.on_episode, EVENT_QOS)
        self.create_subscription(Float64MultiArray, "observation", self.on_observation, STEP_QOS)

    def on_observation(self, msg):
        self.observations += 1

    def on_rep(self, msg):
        step = unpack_step(msg)
        self.reps.append([step.episode, step.step, list(step.labels), int(step.values.size)])

    def on_near(self, msg):
        r = parse_nearest_opponent(msg)
        self.nearest.append([r.episode, r.step, msg.message, r.opponent, r.distance, r.novel])

    def on_episode(self, msg):
        event = parse_episode_event(msg)
        if event["kind"] == "episode_end":
            self.ends.append(event)


def main():
    args = rclpy.utilities.remove_ros_args(sys.argv)
    out, episodes = args[1], int(args[2])
    rclpy.init(args=sys.argv)
    node = PlannerProbe(episodes)
    try:
        while rclpy.ok() and len(node.ends) < episodes:
            node.listen_when_matched()
            rclpy.spin_once(node, timeout_sec=0.1)
        for _ in range(10):  # the last step's messages may trail the episode_end on other topics
            rclpy.spin_once(node, timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        with open(out, "w") as f:
            json.dump({"representations": node.reps, "nearest": node.nearest, "episode_ends": node.ends}, f)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
