"""agent_node: the ego. Pairs observation(e, t) with representation(e, t) and publishes action(e, t).

With ``policy`` (an import path, mpr_ros.envs.parallel's policy or factory), a scripted or user planner
(obs, z) -> action plays instead of a checkpoint, so a PettingZoo env runs in the lockstep graph before any
learned policy exists; z is None and representations are not waited for.

Acts greedily by default (``epsilon``), with the DQN of the checkpoint (Push), or the PPO's mean force
(Keep) or most probable goalkeeper action (Football). It does not act on the final
observation of an episode (t = episode_length, known from episode_start). A repeated observation (e, t) (the
bridge re-publishes after an action timeout) gets the same action again, from the cache. Observations and
representations wait (keyed by (e, t)) until their partner and their episode_start are in; anything older
than the current episode is dropped and counted, except an episode_start that goes back: the bridge
started again (``bridge_restarts``), and what was kept of its old run is dropped. A checkpoint announcement
is loaded at once, from the file or its bytes as encoder_node does (a damaged file, one for another env or of
another SHA-256 is rejected and the old one stays), and switched in at the next episode start.

A managed (lifecycle) node (common.EpisodeNode): configure checks the env and the policy, loads the
checkpoint and creates the action publisher; activate subscribes; with ``autostart`` (default) it does both
at start-up.
"""
from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from std_msgs.msg import Float64MultiArray

from msg_bridge.contract import EPISODE_START, pack_step_cdr, unpack_step_cdr
from msg_bridge.errors import ContractError
from msg_bridge.qos import EVENT_QOS, STEP_QOS, describe
from mpr_ros.checkpoint import CheckpointError, file_sha256
from mpr_ros.envs.parallel import make_policy, register_parallel, resolve
from mpr_ros.nodes.common import ConfigureError, EpisodeNode, declare, declare_parallel_setup, run
from mpr_ros.nodes.parameters import SEED_RANGE
from mpr_ros.policy import default_checkpoint, load_learner
from mpr_ros.simulation import env_spec, make_actor

MAX_WAITING = 2000


class AgentNode(EpisodeNode):

    def __init__(self):
        super().__init__("agent_node")
        path = declare(self, "checkpoint", "", "Checkpoint file (.safetensors); empty = the checkpoint "
                                               "the package ships for env (push, keep, football).")
        self.env = declare(self, "env", "push", "Env of the observations (push, keep, football, pettingzoo "
                                                "with the bridge's factory, ego and opponent, or another "
                                                "registered env); checkpoints of another env are rejected.")
        setup = declare_parallel_setup(self, self.env)
        policy = declare(self, "policy", "", "Import path 'pkg.mod:name' of a policy (obs, z) -> action that "
                                             "plays instead of the checkpoint's (z is None: representations "
                                             "are not used), or of its factory (a class, or a function of "
                                             "seed and/or action_space), made anew each episode; empty = the "
                                             "checkpoint's policy.")
        self.epsilon = declare(self, "epsilon", 0.0, "Probability of a uniformly random action (0 = greedy); "
                                                     "live: from the next action.", value_range=(0.0, 1.0))
        seed = declare(self, "seed", 0, "Seed of the epsilon-greedy generator (and of the policy factory).",
                       value_range=SEED_RANGE)
        self.setup, self.policy_path, self.seed = setup, policy, seed
        self.start_checkpoint = path
        """The checkpoint parameter; empty: the env's shipped one, resolved at configure."""
        self.checkpoint_path = f"policy {self.policy_path}" if self.policy_path else path
        self.policy = self.learner = self.actor = None
        self.in_process: dict[str, str] = {}
        """Topic -> kind ('observation', 'representation') of the inputs an encoder of this process hands
        over (encoder_agent), which agent_node therefore does not subscribe to."""
        self.declare_checkpoint_source()
        self.start_up()

    # --- lifecycle (common.EpisodeNode) -------------------------------------------------------
    def configure(self) -> None:
        try:
            if self.setup is not None:
                self.env = register_parallel(self.setup).name
            self.spec = env_spec(self.env)
            self.policy = resolve(self.policy_path, "policy") if self.policy_path else None
            # a factory that cannot make a policy fails here, not at the first episode
            self.play = None if self.policy is None else make_policy(self.policy, self.seed,
                                                                     self.spec.action_space)
        except (ValueError, TypeError) as err:
            raise ConfigureError(f"cannot start with env {self.env} and policy {self.policy_path!r}: "
                                 f"{err}") from None
        self.rng = np.random.default_rng(self.seed)
        if self.policy is not None:
            self.z_labels = ()
        else:
            try:
                self.checkpoint_path = self.start_checkpoint or str(default_checkpoint(self.env))
                self.learner, _ = load_learner(self.checkpoint_path, self.env)
                self.checkpoint_sha256 = file_sha256(self.checkpoint_path)
            except (CheckpointError, ValueError) as err:
                raise ConfigureError(f"cannot start with env {self.env}: {err}") from None
            self.actor = make_actor(self.learner)
            # fixed while configured: a checkpoint of another embedding size is rejected (load_checkpoint)
            self.z_labels = tuple(f"z_{i}" for i in range(self.learner.config.phi.embedding_dim))

        self.action_pub = self.output(Float64MultiArray, "action", EVENT_QOS)
        self.lengths: dict[int, int] = {}
        self.obs: dict[tuple[int, int], np.ndarray] = {}
        self.reps: dict[tuple[int, int], np.ndarray] = {}
        self.last: tuple[tuple[int, int], bytes] | None = None
        played = self.checkpoint_path if self.policy else f"checkpoint {self.checkpoint_path}"
        self.get_logger().info(f"{played}, epsilon {self.epsilon}, seed {self.seed}; "
                               f"action QoS {describe(EVENT_QOS)}")

    def subscribe(self) -> None:
        # raw: the step's critical path reads the bytes itself (contract.unpack_step_cdr), no message object
        for name, callback in (("observation", self.on_observation),
                               ("representation", self.on_representation)):
            if self.resolve_topic_name(name) not in self.in_process:
                self.listen(Float64MultiArray, name, callback, STEP_QOS, raw=True)
        self.listen(DiagnosticStatus, "episode", self.on_episode, EVENT_QOS)

    def release(self) -> None:
        super().release()
        self.policy = self.learner = self.actor = self.play = None
        self.obs, self.reps, self.lengths, self.last = {}, {}, {}, None

    @property
    def uses_representation(self) -> bool:
        return self.learner is not None and self.learner.phi is not None

    # --- checkpoints (EpisodeNode switches them at episode boundaries) ------------------------
    def load_checkpoint(self, path: str, data: bytes | None = None):
        if self.policy is not None:
            raise ValueError(f"agent_node plays the policy {self.policy_path}, not a checkpoint")
        learner, _ = load_learner(path, self.env, data)
        got, expected = learner.config.phi.embedding_dim, self.learner.config.phi.embedding_dim
        if got != expected:
            raise CheckpointError(f"checkpoint {path} has {got}-d representations, expected {expected}")
        return learner

    def use_checkpoint(self, learner) -> None:
        self.learner, self.actor = learner, make_actor(learner)
        self.get_logger().info(f"now acting with {self.checkpoint_path}")

    def on_episode(self, msg: DiagnosticStatus) -> None:
        before = self.episode
        if self.follow_episode(msg) != EPISODE_START:
            return
        e = self.episode
        restarted = before is not None and e < before  # nothing of the old run is answered
        if restarted:
            self.last = None
        if self.policy is not None:
            self.play = make_policy(self.policy, int(self.rng.integers(2**31)), self.spec.action_space)
        self.lengths = {k: v for k, v in self.lengths.items() if k >= e - 1 and not restarted}
        self.lengths[e] = self.episode_length
        for store in (self.obs, self.reps):
            for key in [k for k in store if k[0] < e or restarted and k[0] > e]:
                del store[key]
                self.reject("stale_episode", f"{key} of an episode that never started")
        for key in sorted(self.obs):
            self.try_act(key)

    def accept(self, msg: bytes, labels: tuple[str, ...], store: dict, kind: str):
        arrived = self.trace.stamp()
        self.counters[f"{kind}s_received"] += 1
        try:
            step = unpack_step_cdr(msg, labels)
        except ContractError as err:
            self.reject(err.reason, f"{kind}: {err}")
            return None
        self.trace.mark("obs_in" if kind == "observation" else "rep_in", step.key, arrived)
        length = self.lengths.get(step.episode)
        if length is not None and step.step == length:
            # the final observation (the trainer's T+1-th) and its representation: no action, even when the
            # next episode has already started
            self.counters[f"final_{kind}s"] += 1
            return None
        if length is not None and step.step > length:
            self.reject("wrong_step", f"{kind} {step.key} beyond episode length {length}")
            return None
        if self.episode is not None and step.episode < self.episode:
            self.reject("stale_episode", f"{kind} {step.key}, expected episode {self.episode}")
            return None
        if self.episode is not None and step.episode > self.episode + 1:
            self.reject("unknown_episode", f"{kind} {step.key}: episode {step.episode} has not started "
                                           f"(current {self.episode})")
            return None
        if self.last is not None and self.last[0] == step.key:
            self.counters[f"duplicate_{kind}s"] += 1
            if kind == "observation":  # a re-published step: answer it again
                self.action_pub.publish(self.last[1])
                self.counters["actions_republished"] += 1
            return None
        if len(store) >= MAX_WAITING:
            self.reject("pending_overflow", f"{kind} {step.key}: {MAX_WAITING} already wait for a partner")
            return None
        store[step.key] = step.values
        return step.key

    def on_observation(self, msg: bytes) -> None:
        key = self.accept(msg, self.spec.obs_labels, self.obs, "observation")
        if key is not None:
            self.try_act(key)

    def on_representation(self, msg: bytes) -> None:
        if not self.uses_representation:
            self.counters["representations_ignored"] += 1
            return
        key = self.accept(msg, self.z_labels, self.reps, "representation")
        if key is not None:
            self.try_act(key)

    def take_in_process(self, topics: dict[str, str]) -> None:
        """From now on the encoder of this process hands over what it takes or publishes on ``topics`` (topic
        -> 'observation' or 'representation'; encoder_agent): agent_node reads those from ``hand_over``, not
        from subscriptions of its own, which it drops if it has them."""
        # only its own topics (a node-targeted remapping can give the encoder others)
        self.in_process = {topic: kind for topic, kind in topics.items()
                           if self.resolve_topic_name(kind) == topic}
        for sub in [s for s in self.inputs if s.topic_name in self.in_process]:
            self.inputs.remove(sub)
            self.destroy_subscription(sub)

    def hand_over(self, topic: str, msg: bytes) -> None:
        """A message the encoder of this process took or published on ``topic``, at once, as the subscription
        would have delivered it (its callbacks, so everything is checked and counted as before)."""
        kind = self.in_process.get(topic)
        if kind is None or self.lifecycle_state != "active":
            return
        self.counters[f"{kind}s_in_process"] += 1
        (self.on_observation if kind == "observation" else self.on_representation)(msg)

    def try_act(self, key: tuple[int, int]) -> None:
        e, t = key
        if e != self.episode or key not in self.obs or (self.uses_representation and key not in self.reps):
            return
        obs = self.obs.pop(key)
        z = self.reps.pop(key, None)
        if t >= self.episode_length:  # held before its episode_start told the length
            if t == self.episode_length:
                self.counters["final_observations"] += 1
            else:
                self.reject("wrong_step", f"observation {key} beyond episode length {self.episode_length}")
            return
        if self.play is None:
            action = self.actor.act(obs, z, self.epsilon, self.rng)
        else:
            try:
                action = self.play(obs, None)
            except (ValueError, TypeError, IndexError) as err:
                self.reject("policy_failed", f"the policy on observation {key}: {err}")
                return
        try:
            msg = pack_step_cdr(e, t, self.spec.action_labels,
                                np.asarray(action, dtype=np.float64).reshape(-1))
        except (ContractError, ValueError, TypeError) as err:
            self.reject("policy_action", f"action {action!r} for {key}: expected "
                                         f"{len(self.spec.action_labels)} finite values: {err}")
            return
        self.trace.mark("action_out", key)
        self.action_pub.publish(msg)
        self.last = (key, msg)
        self.counters["actions_published"] += 1

    def check_parameter(self, name: str, value) -> str | None:
        if name == "epsilon" and self.policy is not None:
            return f"epsilon does nothing here: agent_node plays the policy {self.policy_path}"
        return None

    def diagnostics_extra(self) -> dict:
        return self.checkpoint_extra()


def main(args=None) -> int:
    return run(AgentNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
