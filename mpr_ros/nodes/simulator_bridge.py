"""simulator_bridge: owns the env and the scripted opponent; steps in lockstep with the ego agent.

Per step: observation(e, t) out, wait for action(e, t), step, joint_action(e, t) and reward(e, t) out, then
observation(e, t+1). ``episode`` carries episode_start before the first observation and episode_end (return,
steps, status) after the final one (t = episode_length), each naming the bridge's ``source`` (default: its
namespace). ``/clock`` carries sim time = global step * dt.

Startup: no episode starts before ``min_subscribers`` subscriptions match observation, as many (or
``min_episode_subscribers``, for listeners of episode events only) match episode, and an action publisher
matches (so nothing of the first episode is lost); ``startup_timeout`` s at most.

Timeout (the README's contract): when no action for the current step arrives within ``action_timeout`` s,
the bridge logs, counts ``action_timeouts`` and re-publishes the same observation (and episode_start at
t = 0); the encoder and agent answer a repeated step from their cache, never by re-running phi. After
``max_retries`` re-publications the episode ends as ``status=aborted`` with the return so far; the env never
steps with a stale or invented action. Actions for any other step are logged, counted and dropped.

Football (``env:=football``): the opponents are shooters of the pool folder ``pool`` (pi_<id>); every
named shooter is loaded at startup, and an id the pool lacks, a damaged or foreign shooter file, or a
missing football extra is logged as one error naming the id or file and what was expected, and the bridge
exits with code 1 (no traceback). Actions are goalkeeper actions, integers 0..11; anything else is
rejected, logged, counted and dropped as for Push.

PettingZoo (``env:=pettingzoo``): any ParallelEnv, named by ``factory``, ``env_kwargs``, ``ego`` and
``opponent`` (mpr_ros.envs.parallel): registered under ``name`` at startup, the opponents and the policies of
the ``others`` import paths; a space the contract cannot carry, an agent the env lacks, an other agent
without a policy or a name that does not import is one error line and exit code 1. Actions are checked
against the ego's space (Discrete: an integer in range; Box: each value within its bounds). An episode the
env ends before episode_length ends with its real steps; the agent's action for that final observation
(it cannot know) is counted as ``actions_after_early_end`` and dropped.

At start it publishes the env's spec on ``env_spec`` (std_msgs/String, JSON of mpr_ros.envs.spec_dict with
the run's opponent labels; latched: reliable, transient_local, depth 1), so a recorder writes it into the
bag and online listeners learn the labels and spaces without env code.

Exits (code 0) after ``episodes`` episodes (0 = run forever), so a launcher knows it is done.
"""
from __future__ import annotations

import time

import torch
from rosgraph_msgs.msg import Clock
from rclpy.duration import Duration
from rclpy.time import Time

from diagnostic_msgs.msg import DiagnosticStatus
from msg_bridge.contract import (EPISODE_END, EPISODE_START, env_spec_message, episode_event, pack_step_cdr,
                                 unpack_step_cdr)
from msg_bridge.errors import ContractError
from msg_bridge.qos import CLOCK_QOS, EVENT_QOS, LATCHED_QOS, STEP_QOS, describe
from mpr_ros.envs import spec_dict
from mpr_ros.envs.football import FootballNotInstalledError
from mpr_ros.envs.parallel import register_parallel
from mpr_ros.nodes.common import CountedNode, StartupError, declare, declare_parallel_setup, run
from mpr_ros.nodes.parameters import INT_MAX, SEED_RANGE
from mpr_ros.simulation import Simulation, env_spec
from std_msgs.msg import Float64MultiArray, String


class SimulatorBridge(CountedNode):

    def __init__(self):
        super().__init__("simulator_bridge")
        env = declare(self, "env", "push", "Environment of the core to simulate: push (discrete actions), "
                                           "keep (continuous forces), football (1v1 Football, discrete "
                                           "goalkeeper actions; needs the football extra), pettingzoo (a "
                                           "PettingZoo ParallelEnv named by factory, ego, opponent) or "
                                           "another registered env.")
        setup = declare_parallel_setup(self, env)
        others = declare(self, "others", "", "env pettingzoo: the policies of the agents other than ego and "
                                             "opponent: 'agent=pkg.mod:name,...', or one 'pkg.mod:name' for "
                                             "every agent not named.")
        opponents = declare(self, "opponents", "test",
                            "Opponent set, one drawn uniformly per episode: 'train', 'test', or a list. "
                            "Push: thresholds d such as '0.5' or '0.1,0.3'; Keep: (angle, distance, force) "
                            "triples such as '(45,1,0.5)'; Keep's 'test': a new random opponent per episode; "
                            "Football: shooter ids of the pool such as '5' or '3,4' ('train' = 0,0,1,2, "
                            "'test' = 3..9); pettingzoo: import paths such as 'pkg.mod:policy_a,"
                            "pkg.mod:policy_b' (policies obs -> action, or factories of seed and "
                            "action_space).",
                            dynamic_typing=True)
        pool = declare(self, "pool", "", "Football: folder of the shooter pool; empty = the pool shipped in "
                                         "the package (mpr_ros/data/football_pool).")
        seed = declare(self, "seed", 0, "Seed of the env and of the opponent draw (same seed, same "
                                        "episodes).", value_range=SEED_RANGE)
        self.episodes = declare(self, "episodes", 0, "Episodes to play before exiting; 0 = run forever.",
                                value_range=(0, INT_MAX))
        self.action_timeout = declare(self, "action_timeout", 5.0,
                                      "Seconds to wait for the action of the current step before "
                                      "re-publishing its observation; live: the running wait too.",
                                      value_range=(0.001, 3600.0))
        self.max_retries = declare(self, "max_retries", 3,
                                   "Re-publications of one step's observation before the episode ends as "
                                   "aborted; live: from the next timeout.", value_range=(0, 1000))
        self.min_subscribers = declare(self, "min_subscribers", 2,
                                       "Subscriptions to observation and episode to wait for before the "
                                       "first episode (encoder_node + agent_node).", value_range=(0, 1000))
        self.min_episode_subscribers = declare(
            self, "min_episode_subscribers", 0,
            "Subscriptions to episode to wait for, when more listen to episode than to observation (the "
            "launcher's monitor); 0: min_subscribers.", value_range=(0, 1000)) or self.min_subscribers
        self.startup_timeout = declare(self, "startup_timeout", 120.0,
                                       "Seconds to wait for subscribers before giving up (exit code 1).",
                                       value_range=(0.0, 86400.0))
        self.source = declare(self, "source", "", "The name this bridge's episode events carry as their "
                                                  "source (a fleet's trainer tells robots apart by it); "
                                                  "empty = the node's namespace.") or self.get_namespace()
        self.publish_clock = declare(self, "publish_clock", True, "Publish /clock (sim time = global step * "
                                                                  "dt).")
        try:
            if setup is not None:
                env = register_parallel(setup).name
            threads = env_spec(env).torch_threads  # Football: 1, as in the in-process reference
            if threads is not None:
                torch.set_num_threads(threads)
            self.sim = Simulation(env, str(opponents), seed, config=others if setup else None,
                                  pool=pool or None)
        except (ValueError, FootballNotInstalledError) as err:  # CheckpointError is a ValueError
            self.get_logger().error(f"cannot start env {env} with opponents {str(opponents)!r}"
                                    f"{f' and pool {pool}' if pool else ''}: {err}")
            raise StartupError(str(err)) from None
        self.env_name = env
        self.ended_early: tuple[int, int] | None = None

        self.obs_pub = self.create_publisher(Float64MultiArray, "observation", STEP_QOS)
        self.joint_pub = self.create_publisher(Float64MultiArray, "joint_action", STEP_QOS)
        self.reward_pub = self.create_publisher(Float64MultiArray, "reward", STEP_QOS)
        self.episode_pub = self.create_publisher(DiagnosticStatus, "episode", EVENT_QOS)
        self.clock_pub = self.create_publisher(Clock, "/clock", CLOCK_QOS) if self.publish_clock else None
        # raw, and the per-step messages published as bytes (contract.pack_step_cdr): the step's critical
        # path makes no message object and serializes nothing
        self.action_sub = self.create_subscription(Float64MultiArray, "action", self.on_action, EVENT_QOS,
                                                   raw=True)
        # latched, so that a recorder writes it into the bag and a listener joining late still learns it
        self.spec_pub = self.create_publisher(String, "env_spec", LATCHED_QOS)
        spec = spec_dict(self.sim.spec, [o.label for o in self.sim.opponents])
        self.spec_pub.publish(env_spec_message(spec))

        self.current: tuple[int, int] | None = None
        self.awaiting = False
        self.ret = 0.0
        self.retries = 0
        self.global_step = 0
        self.episodes_done = 0
        self.last_sent = 0.0
        self.obs_msg = None
        self.start_msg = None
        self.started_at = time.monotonic()
        self.ready_at = None
        self.startup_timer = self.create_timer(0.1, self.check_ready)
        self.timeout_timer = self.create_timer(min(0.05, self.action_timeout / 4), self.check_timeout)
        self.get_logger().info(
            f"env {env}, opponents {[o.label for o in self.sim.opponents]}, seed {seed}, episodes "
            f"{self.episodes or 'forever'}, action_timeout {self.action_timeout} s x {self.max_retries} "
            f"retries; "
            f"observation/joint_action/reward QoS {describe(STEP_QOS)}, action/episode {describe(EVENT_QOS)}")

    # --- startup ---------------------------------------------------------------------------
    def check_ready(self) -> None:
        now = time.monotonic()
        matched = (self.obs_pub.get_subscription_count() >= self.min_subscribers
                   and self.episode_pub.get_subscription_count() >= self.min_episode_subscribers
                   and self.action_sub.get_publisher_count() >= 1)
        if matched and self.ready_at is None:
            self.ready_at = now
        if self.ready_at is not None and now - self.ready_at >= 0.5:  # let discovery finish on the far side
            self.startup_timer.cancel()
            self.get_logger().info(f"{self.obs_pub.get_subscription_count()} observation subscribers "
                                   f"matched; "
                                   "starting")
            self.begin_episode()
        elif now - self.started_at > self.startup_timeout:
            self.startup_timer.cancel()
            self.get_logger().error(
                f"no graph after {self.startup_timeout} s: {self.obs_pub.get_subscription_count()} "
                f"observation "
                f"subscribers (need {self.min_subscribers}), {self.episode_pub.get_subscription_count()} "
                f"episode subscribers (need {self.min_episode_subscribers}), "
                f"{self.action_sub.get_publisher_count()} action publishers (need 1)")
            self.exit_code = 1
            self.done = True

    # --- lockstep --------------------------------------------------------------------------
    def begin_episode(self) -> None:
        e, label, obs = self.sim.start_episode()
        self.ret, self.retries = 0.0, 0
        self.counters["episodes_started"] += 1
        self.start_msg = episode_event(EPISODE_START, e, label, self.env_name, self.sim.episode_length,
                                       source=self.source)
        self.episode_pub.publish(self.start_msg)
        self.send_observation(e, 0, obs)

    def send_observation(self, e: int, t: int, obs) -> None:
        self.obs_msg = pack_step_cdr(e, t, self.sim.obs_labels, obs)
        self.trace.mark("obs_out", (e, t))
        self.obs_pub.publish(self.obs_msg)
        self.counters["observations_published"] += 1
        self.current = (e, t)
        self.awaiting = t < self.sim.episode_length
        self.last_sent = time.monotonic()

    def on_action(self, msg: bytes) -> None:
        arrived = self.trace.stamp()
        self.counters["actions_received"] += 1
        try:
            step = unpack_step_cdr(msg, self.sim.action_labels)
        except ContractError as err:
            self.reject(err.reason, f"action: {err}")
            return
        if step.key == self.ended_early:
            # the agent cannot know that the env ended the episode before episode_length: its action for
            # the final observation is expected, counted and dropped, not a fault
            self.counters["actions_after_early_end"] += 1
            return
        if not self.awaiting or step.key != self.current:
            expected = (f"action for (episode, step) = {self.current}" if self.awaiting
                        else "no action (between steps)")
            self.reject("action_wrong_step", f"expected {expected}, got {step.key}")
            return
        action = self.valid_action(step.values)
        if action is None:
            return
        self.counters["actions_accepted"] += 1
        e, t = self.current
        self.trace.mark("action_in", (e, t), arrived)
        obs, joint, reward, done = self.sim.step(action)
        self.trace.mark("stepped", (e, t))
        self.ret += reward
        self.global_step += 1
        self.retries = 0
        # the next observation first: it is what the encoder and agent wait for
        self.send_observation(e, t + 1, obs)
        self.joint_pub.publish(pack_step_cdr(e, t, self.sim.joint_action_labels, joint))
        self.reward_pub.publish(pack_step_cdr(e, t, ("reward",), [reward]))
        self.publish_time()
        if done:
            self.end_episode("complete")

    def valid_action(self, values):
        """The env's action from an action message's values (labels already checked), or None (rejected)."""
        spec = self.sim.spec
        if spec.num_actions:  # discrete
            value = values[0]
            if value != int(value) or not 0 <= value < spec.num_actions:
                self.reject("action_out_of_range",
                            f"expected an integer action in 0..{spec.num_actions - 1}, got {value}")
                return None
            return int(value)
        low, high = spec.action_space.bounds()
        if (values < low).any() or (values > high).any():
            self.reject("action_out_of_range", f"expected each of {list(spec.action_labels)} within "
                                               f"{spec.action_space.bounds_text()}, got {values.tolist()}")
            return None
        return values.copy()

    def end_episode(self, status: str) -> None:
        e, t = self.current
        if status == "complete" and t < self.sim.episode_length:
            self.ended_early = (e, t)
        self.awaiting = False
        self.episode_pub.publish(episode_event(EPISODE_END, e, self.sim.opponent.label, self.env_name,
                                               self.sim.episode_length, ret=self.ret, steps=t, status=status,
                                               source=self.source))
        self.counters[f"episodes_{status}"] += 1
        self.episodes_done += 1
        self.get_logger().info(f"episode {e} {status} vs {self.sim.opponent.label}: return {self.ret:.4f}")
        if self.episodes and self.episodes_done >= self.episodes:
            self.finish()
        else:
            self.begin_episode()

    def check_timeout(self) -> None:
        if not self.awaiting or time.monotonic() - self.last_sent < self.action_timeout:
            return
        self.counters["action_timeouts"] += 1
        e, t = self.current
        if self.retries >= self.max_retries:
            self.get_logger().error(f"no action for (episode, step) = ({e}, {t}) after {self.retries} "
                                    "re-publications: ending the episode as aborted")
            self.end_episode("aborted")
            return
        self.retries += 1
        self.get_logger().warning(f"no action for (episode, step) = ({e}, {t}) within {self.action_timeout} "
                                  f"s: "
                                  f"re-publishing its observation ({self.retries}/{self.max_retries})")
        if t == 0:
            self.episode_pub.publish(self.start_msg)
        self.obs_pub.publish(self.obs_msg)
        self.counters["observations_republished"] += 1
        self.last_sent = time.monotonic()

    def publish_time(self) -> None:
        if self.clock_pub is not None:
            stamp = Time(nanoseconds=round(self.global_step * self.sim.dt * 1e9))
            self.clock_pub.publish(Clock(clock=stamp.to_msg()))

    def finish(self) -> None:
        self.publish_diagnostics()
        # the final counters too: listeners read the bridge's totals from its last diagnostics
        for pub in (self.episode_pub, self.obs_pub, self.reward_pub, self.joint_pub, self._diag_pub):
            pub.wait_for_all_acked(Duration(seconds=5.0))
        self.get_logger().info(f"done: {self.episodes_done} episodes, {dict(self.counters)}")
        self.done = True

    def diagnostics_extra(self) -> dict:
        return {"episode": self.current[0] if self.current else -1, "episodes_done": self.episodes_done}


def main(args=None) -> int:
    return run(SimulatorBridge, args)


if __name__ == "__main__":
    raise SystemExit(main())
