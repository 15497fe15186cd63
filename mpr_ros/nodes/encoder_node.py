"""encoder_node: phi, one recurrent step per observation (Push: LSTM; Keep, Football: the GRU phi, in numpy
(PhiGRUStepper)), publishing the representation and the nearest opponent.

Subscribes: observation (per step), episode (start resets the recurrent state), checkpoint (latched path and
SHA-256) and checkpoint_data (latched bytes, for a checkpoint not on this disk).
Publishes: representation(e, t) with labels z_0..z_{D-1}; nearest_opponent(e, t) (DiagnosticStatus).

Each observation (e, t) is processed exactly once, in step order. A repeated (e, t) (the bridge re-publishes
after an action timeout) is answered from the cache without stepping phi again. Observations of the next
episode that arrive before its episode_start (separate topics are not ordered) wait for it.

The checkpoint is all it needs: the observation labels and the opponent labels come from the spec the
checkpoint carries (mpr_ros.policy.load_encoder; a checkpoint written before specs travelled: its registered
env's), so ``-p checkpoint:=phi.safetensors`` runs for any env, with no env code, on a full or a
representation-only checkpoint. ``env``, when given, is a check against the checkpoint's spec.

Checkpoint reload: a new checkpoint is loaded and validated as soon as it is announced (a damaged file or one
for another env is rejected there and the old one stays), and it is switched in at the next episode_start
(at once when no episode is running), so one episode is encoded by one phi from start to end and no
observation is dropped or processed twice. It is read from the announced path when the file here has the
announced SHA-256, else from the bytes of that hash (common.EpisodeNode). A checkpoint of another spec
(labels, spaces) is rejected naming both. ``observations_processed`` and ``checkpoint_loads`` in diagnostics
count it.

One robot or N: ``namespaces:=[/robot1,/robot2]`` (or a comma list) serves the robots of those namespaces
from one process, one phi: each namespace is one source, with its own episode, recurrent state, pending
observations and cache, and its representation and nearest_opponent go to that namespace's topics, so each
robot's agent_node runs unchanged. A new checkpoint is read from the first namespace's checkpoint topics
(the trainer announces it in each) and each source switches to it at its own next episode start. Without
``namespaces``, the node's own namespace under relative names (remappable).

A managed (lifecycle) node (common.EpisodeNode): configure loads and validates the checkpoint and creates
the publishers, activate subscribes; with ``autostart`` (default) it does both at start-up.
"""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticStatus
from std_msgs.msg import Float64MultiArray

from msg_bridge.contract import (EPISODE_START, StepData, nearest_opponent_status, pack_step_cdr,
                                 unpack_step_cdr)
from msg_bridge.errors import ContractError
from msg_bridge.qos import EVENT_QOS, LATCHED_QOS, STEP_QOS, describe
from mpr_ros.checkpoint import CheckpointError, file_sha256
from mpr_ros.nodes.common import EpisodeNode, declare, declare_namespaces, run, topic_in
from mpr_ros.envs import describe_spec, spec_identity
from mpr_ros.policy import EpisodeEncoder, default_checkpoint, default_novelty_threshold, load_encoder

MAX_PENDING = 1000


class EncoderNode(EpisodeNode):

    def __init__(self):
        super().__init__("encoder_node")
        path = declare(self, "checkpoint", "",
                       "Checkpoint file (.safetensors); empty = the checkpoint the package ships for env "
                       "(push, keep, football; Push's when env is empty).")
        self.env = declare(self, "env", "", "Optional check: the env the observations come from; a "
                                            "checkpoint whose spec is of another env (or, for a registered "
                                            "env, of other labels or spaces) is refused. Empty: the "
                                            "checkpoint's spec alone decides.")
        self.novelty_threshold = declare(self, "novelty_threshold", 0.0,
                                         "Distance to the nearest reference beyond which the opponent is "
                                         "'unknown'; 0 = the checkpoint's largest d2 between training "
                                         "opponents. Live: from the next reading.",
                                         value_range=(0.0, 1e9))
        self.start_checkpoint = self.checkpoint_path = path
        """The checkpoint parameter; empty: the env's shipped one, resolved at configure."""
        self.hand_over = None
        """topic, bytes -> None: who in this process takes each observation as it comes in and each
        representation as it is published (encoder_agent: agent_node.hand_over)."""
        self.encoder: EpisodeEncoder | None = None
        self.sources: list[Source] = []
        self.namespaces = declare_namespaces(self, "are encoded (one source each)")
        self.declare_checkpoint_source(self.namespaces[0] if self.namespaces else "")
        self.start_up()

    def served_topics(self) -> dict[str, str]:
        """The topics of one robot (no ``namespaces``) whose messages this encoder takes and publishes, as
        resolved names: observation and representation; with ``namespaces``, none (several robots)."""
        if self.namespaces:
            return {}
        return {self.resolve_topic_name(name): name for name in ("observation", "representation")}

    # --- lifecycle (common.EpisodeNode) -------------------------------------------------------
    def configure(self) -> None:
        self.checkpoint_path = self.start_checkpoint or str(default_checkpoint(self.env))
        self.encoder, self.spec = self.load(self.checkpoint_path)
        self.checkpoint_sha256 = file_sha256(self.checkpoint_path)
        self.obs_labels = tuple(self.spec["obs_labels"])
        self.z_labels = tuple(f"z_{i}" for i in range(self.encoder.embedding_dim))
        self.sources = [Source(self, ns) for ns in self.namespaces or [""]]
        self.get_logger().info(
            f"checkpoint {self.checkpoint_path} ({self.encoder.metadata['method']}"
            f"{', representation only' if self.encoder.metadata.get('representation_only') else ''}), env "
            f"spec {describe_spec(self.spec)}, novelty threshold "
            f"{self.encoder.novelty_threshold:.4g}; observation/representation QoS {describe(STEP_QOS)}, "
            f"checkpoint {describe(LATCHED_QOS)}")

    def subscribe(self) -> None:
        for source in self.sources:
            source.subscribe()

    def release(self) -> None:
        super().release()
        self.encoder, self.sources = None, []

    def load(self, path: str, data: bytes | None = None) -> tuple[EpisodeEncoder, dict]:
        encoder, spec = load_encoder(path, self.env or None, self.novelty_threshold, data)
        if len(encoder.labels) == 0:
            raise CheckpointError(f"checkpoint {path} has no reference representations")
        return encoder, spec

    # --- checkpoints (EpisodeNode switches them at episode boundaries) ------------------------
    def load_checkpoint(self, path: str, data: bytes | None = None) -> EpisodeEncoder:
        encoder, spec = self.load(path, data)
        if spec_identity(spec) != spec_identity(self.spec):
            raise CheckpointError(f"checkpoint {path} is of env spec {describe_spec(spec)}, this encoder "
                                  f"reads {describe_spec(self.spec)}")
        if encoder.embedding_dim != self.encoder.embedding_dim:
            raise CheckpointError(f"checkpoint {path} has {encoder.embedding_dim}-d representations, "
                                  f"expected {self.encoder.embedding_dim}")
        return encoder

    def use_checkpoint(self, encoder: EpisodeEncoder) -> None:
        self.encoder = encoder
        self.counters["processed_since_checkpoint"] = 0
        self.get_logger().info(f"now encoding with {self.checkpoint_path}")

    def between_episodes(self) -> bool:
        return all(source.ended for source in self.sources)

    def apply_parameter(self, name: str, value) -> None:
        super().apply_parameter(name, value)
        if name == "novelty_threshold":  # the encoders in use, each source's too; load() gives the next ones
            for encoder in {id(e): e for e in [self.encoder] + [s.encoder for s in self.sources]}.values():
                encoder.novelty_threshold = (default_novelty_threshold(encoder.metadata) if value <= 0
                                             else float(value))

    def diagnostics_extra(self) -> dict:
        extra = self.checkpoint_extra()
        episodes = {source.name: -1 if source.episode is None else source.episode for source in self.sources}
        if len(self.sources) == 1:
            extra["episode"] = episodes[self.sources[0].name]
        else:  # the node follows no episode of its own: each source's, by its namespace
            del extra["episode"]
            extra.update({f"episode{name}": e for name, e in episodes.items()})
        if self.encoder is None:  # unconfigured
            return extra
        return {**extra, "novelty_threshold": f"{self.encoder.novelty_threshold:g}"}


class Source:
    """One robot's stream through the encoder: its topics, episode, recurrent state and waiting steps.

    ``ns`` "" is the node's own namespace under relative names. Its episode runs on the phi that was
    current at its episode_start (``encoder``), whatever another source switched to since. Made at
    configure (the publishers); subscribed at activate.
    """

    def __init__(self, node: EncoderNode, ns: str):
        self.node, self.name = node, ns or node.get_namespace()

        self.ns = ns
        self.rep_pub = node.output(Float64MultiArray, self.topic("representation"), STEP_QOS)
        self.near_pub = node.output(DiagnosticStatus, self.topic("nearest_opponent"), STEP_QOS)
        self.episode: int | None = None
        self.episode_length = 0
        self.ended = True
        self.encoder: EpisodeEncoder = node.encoder
        self.state = None
        self.next_step = 0
        self.last: tuple[tuple[int, int], list] | None = None
        self.pending: dict[tuple[int, int], StepData] = {}

    def topic(self, name: str) -> str:
        return topic_in(self.ns, name) if self.ns else name

    def subscribe(self) -> None:
        # raw: the step's critical path reads the bytes itself (contract.unpack_step_cdr), no message object
        self.node.listen(Float64MultiArray, self.topic("observation"), self.on_observation, STEP_QOS,
                         robot_input=True, raw=True)
        self.observation_topic = self.node.inputs[-1].topic_name
        self.node.listen(DiagnosticStatus, self.topic("episode"), self.on_episode, EVENT_QOS,
                         robot_input=True)

    # --- episodes ----------------------------------------------------------------------------
    def on_episode(self, msg: DiagnosticStatus) -> None:
        before = self.episode
        if self.node.follow_episode(msg, self) != EPISODE_START:
            return
        restarted = before is not None and self.episode < before  # nothing of the old run is answered
        if restarted:
            self.last = None
        self.encoder, self.state = self.node.encoder, None
        self.next_step = 0
        for key in sorted(k for k in self.pending if k[0] <= self.episode or restarted):
            step = self.pending.pop(key)
            if key[0] == self.episode:
                self.process(step)
            else:
                self.node.reject("stale_episode", f"observation {key} of an episode that never started")

    # --- observations ------------------------------------------------------------------------
    def on_observation(self, msg: bytes) -> None:
        node = self.node
        arrived = node.trace.stamp()
        if node.hand_over is not None:  # first: the agent holds the observation until its representation
            node.hand_over(self.observation_topic, msg)
        node.counters["observations_received"] += 1
        try:
            step = unpack_step_cdr(msg, node.obs_labels)
        except ContractError as err:
            node.reject(err.reason, f"observation: {err}")
            return
        node.trace.mark("obs_in", step.key, arrived)
        e, t = step.key
        if self.episode is not None and e == self.episode:
            self.process(step)
        elif self.episode is None or e == self.episode + 1:
            if len(self.pending) >= MAX_PENDING:
                node.reject("pending_overflow", f"observation {step.key}: {MAX_PENDING} already wait for "
                                                "their episode_start")
                return
            self.pending[step.key] = step  # waits for its episode_start
        elif e < self.episode:
            node.reject("stale_episode", f"observation {step.key}, expected episode {self.episode}")
        else:
            node.reject("unknown_episode", f"observation {step.key}: episode {e} has not started (current "
                                           f"{self.episode})")

    def process(self, step: StepData) -> None:
        node = self.node
        e, t = step.key
        if self.last is not None and self.last[0] == step.key:
            node.counters["duplicate_observations"] += 1
            for out in self.last[1]:
                self.publish(out)
            return
        if t != self.next_step or t > self.episode_length:
            node.reject("wrong_step", f"observation {step.key}, expected step {self.next_step} of episode "
                                      f"{e} "
                                      f"(length {self.episode_length})")
            return
        self.encoder.state = self.state
        z = self.encoder.step(step.values)
        self.state = self.encoder.state
        self.next_step += 1
        node.counters["observations_processed"] += 1
        node.counters["processed_since_checkpoint"] += 1
        outs = [pack_step_cdr(e, t, node.z_labels, z)]
        self.last = (step.key, outs)
        node.trace.mark("rep_out", step.key)
        self.publish(outs[0])  # first: the agent waits for the representation, no one for the readout
        reading = self.encoder.nearest(z)
        if reading is not None:
            outs.append(nearest_opponent_status(e, t, reading.opponent, reading.distance, reading.novel))
            self.publish(outs[1])

    def publish(self, msg) -> None:
        if isinstance(msg, bytes):  # the representation, serialized
            self.rep_pub.publish(msg)
            if self.node.hand_over is not None:
                self.node.hand_over(self.rep_pub.topic_name, msg)
            self.node.counters["representations_published"] += 1
        else:
            self.near_pub.publish(msg)


def main(args=None) -> int:
    return run(EncoderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
