"""trainer_node: fits phi to d2 from the live graph (online) or from bags (offline), one routine (fit.py).

Offline, from bags (directories, bare .mcap files, or folders of them; ours, rosbags', ``ros2 bag record``'s):

    trainer_node --bags bags/push_sampling --output /tmp/phi.safetensors [--epochs 20] [--opponents train]
    trainer_node --ros-args -p bags:=bags/push_sampling -p output:=/tmp/phi.safetensors   # as a node

It reads the bags' episodes (msg_bridge.bag.load_episodes: the online trainer's EpisodeAssembler), estimates
d2 per opponent label from their joint actions (the bags' episodes are the sampling episodes: record them
with a fixed ego policy, e.g. ``mpr_graph --epsilon 1`` for the paper's uniformly random ego), fits phi on
the episodes of the ``opponents`` labels with ``fit.fit`` (mpr_ros.nodes.bag_training reads the bags,
mpr_ros.offline decides and fits without ROS) and writes one checkpoint that encoder_node and
agent_node load unchanged (the starting checkpoint's q.* carried over), plus ``<output stem>.json``: the
bags used or skipped (each with its problem), loss and rank correlation with d2 per epoch, and for the
episodes of other labels (e.g. the test opponent d = 0.5) the nearest known opponent of each. A bag that
fails (truncated beyond use, corrupt, empty, without the contract's topics, of other types, episodes
without labels) is reported with its problem and the others are used. Nothing is written over: an existing
output is refused (``--overwrite`` to replace it). As a node it announces the checkpoint on ``checkpoint``
and exits.

The env comes from the bags: a bag recorded from a graph carries its env spec (the bridge's latched
``env_spec`` topic: labels, action spaces, episode length, learner, opponents); a bag recorded before the
topic existed (bags/ in the repo) is of its episode events' env, as registered. No ``--env`` is needed.
Bags of several specs (bag_specs groups them by spec_identity) are refused with each spec named (name,
labels, spaces, learner) and its bags listed; ``--spec NAME`` picks one (several of one name: choose their
bags by ``--namespace`` or by path), and the bags of the others are reported as skipped. A starting
checkpoint of another spec than the bags' is refused naming both. Every checkpoint written carries the spec;
without policy weights to carry (a fresh phi, ``--fresh``) or with ``--representation-only`` it is
representation-only: phi, references, d2, opponent labels and spec, which encoder_node loads on its own and
agent_node refuses.

    trainer_node --bags my_robot_bags/ --output /tmp/phi.safetensors --spec my_robot --representation-only

Every env is fitted from its description (mpr_ros.envs.resolve_spec: the registered one, or the spec's own):
Push's and Football's discrete joint actions through symmetric KL over joint-action tables, Keep's
continuous forces (the joint_action message's ego_force_x, ego_force_y, opponent_force_x, opponent_force_y)
through sliced Wasserstein over (a, a_o) samples; a DQN checkpoint's LSTM phi or a PPO checkpoint's GRU phi
(fit.py). ``--checkpoint`` defaults to the env's shipped checkpoint; an env without one (Keep) starts a
fresh phi unless given one:

    trainer_node --bags BAG --output /tmp/keep_phi.safetensors --epochs 100 \
        --checkpoint results/keep/runs/ppo+mpr-nors/seed_0/checkpoint.safetensors

Online:

Subscribes (relative names, remappable): observation, joint_action (Float64MultiArray, STEP_QOS), episode
(DiagnosticStatus, EVENT_QOS), env_spec. Publishes: checkpoint (std_msgs/String, LATCHED_QOS: reliable,
transient_local, depth 1) with the absolute path and SHA-256 of each new checkpoint, checkpoint_data
(std_msgs/UInt8MultiArray, LATCHED_QOS) with its bytes, for robots that do not share this disk; diagnostics
(1 Hz counters).

A fleet: ``namespaces:=[/robot1,/robot2]`` (or ``/robot1,/robot2``) subscribes to those topics in each
namespace, and the checkpoint topics are published in each too. One namespace is one source: steps carry no
source, so the namespace they came on tells them apart, and episodes are assembled per (namespace, episode).
The episode events name their bridge's source; a namespace whose events name a second source (two bridges
in one namespace, whose steps cannot be told apart) has those events rejected (``rejected_shared_namespace``).
Refits use every source's episodes, and each written checkpoint lists the sources it saw (``sources``).
Diagnostics count each namespace's complete episodes (``episodes_from/robot1``). A bridge killed and started
again numbers its episodes from 0 anew: the episode it was killed in is dropped and counted
(``episodes_abandoned``, ``source_restarts``; mpr_ros.episodes) and its new run's episodes are used.

Given no ``env`` parameter, the trainer takes the env from its starting checkpoint's spec, or else from the
bridge's latched ``env_spec`` topic (messages before it are counted as ``rejected_no_spec`` and dropped; an
env_spec of another env later is rejected and logged naming both).

Every ``refit_every`` complete episodes it calls ``mpr_ros.fit.fit`` (the routine the offline trainer uses)
on the buffered episodes in a worker thread, so the subscriptions keep draining while phi trains, and writes
``<output stem>_<n>.safetensors`` atomically (a new name per version: a reader never sees a half-written
file, and the file it loaded stays). Each fit starts from the previous one's phi; the first from the
``checkpoint`` parameter, whose q.* weights every written checkpoint keeps, so agent_node goes on acting.
A write that fails (a full disk) is logged with the space left and counted (``write_failed``); the
temporary file is removed and the last good checkpoint stays announced (the latched topics keep it).

``resume:=true`` (what mpr_graph gives a respawned trainer): start from the newest
``<output stem>_<n>.safetensors`` when there is one, announce it at once, and remove the temporary files of
a write the previous process did not finish.

    python -m mpr_ros.nodes.trainer_node --ros-args -p checkpoint:=/abs/start.safetensors \
        -p output:=/tmp/train/phi.safetensors -p refit_every:=20
"""
from __future__ import annotations

import argparse
import shutil
import sys
import threading
import time
from collections import Counter, deque
from dataclasses import replace
from functools import partial
from pathlib import Path

import torch
from diagnostic_msgs.msg import DiagnosticStatus
from std_msgs.msg import Float64MultiArray, String, UInt8MultiArray

from msg_bridge import contract, qos
from msg_bridge.errors import ContractError
from mpr_ros.checkpoint import (CheckpointError, latest_version, load_checkpoint, next_version,
                                remove_temporaries, versioned_path)
from mpr_ros.episodes import EpisodeAssembler
from mpr_ros.fit import FitConfig, action_sizes, fit, write_checkpoint
from mpr_ros.nodes.bag_training import fit_from_bags
from mpr_ros.representation import PhiConfig
from mpr_ros.nodes.common import CountedNode, declare, declare_namespaces, run, topic_in
from mpr_ros.nodes.parameters import INT_MAX, SEED_RANGE
from mpr_ros.envs import (SpecError, check_spec, checkpoint_spec, describe_spec, env_spec, resolve_spec,
                          spec_dict, spec_identity)

NODE_NAME = "trainer_node"


class TrainerNode(CountedNode):
    """Online trainer: topics -> EpisodeAssembler -> buffer -> fit.fit (worker thread) -> checkpoint."""

    def __init__(self):
        super().__init__(NODE_NAME)
        d = FitConfig()

        def param(name, default, description, value_range=None):
            return declare(self, name, default, description, value_range=value_range)

        self.env = param("env", "", "Environment of the graph; empty: the starting checkpoint's spec, or the "
                                    "bridge's env_spec topic. A checkpoint or an env_spec of another env "
                                    "is refused.")
        start = param("checkpoint", "", "Starting checkpoint (absolute path): its phi is the first fit's "
                                        "starting point and its q.* weights are kept in every output.")
        output = param("output", "", "Output path; versions are written as <stem>_<n>.safetensors beside it.")
        bags = param("bags", "", "Comma list of bags or folders of bags: train once from them (offline) "
                                 "instead of the live topics, announce the checkpoint and exit.")
        self.spec_name = param("spec", "", "Offline: the env to fit when the bags hold several specs (its "
                                           "name); empty: the bags' only one.")
        self.representation_only = param("representation_only", False,
                                         "Write representation-only checkpoints (phi, references, d2, spec; "
                                         "no policy weights).")
        self.opponents = param("opponents", "train", "Offline: labels to fit on: 'train' (the env's training "
                                                     "opponents), 'all', or a comma list; others are held "
                                                     "out and reported.")
        self.refit_every = param("refit_every", 20, "Complete episodes between refits of phi; live: from the "
                                                    "next complete episode.", (1, INT_MAX))
        self.max_episodes = param("max_episodes", 500, "Most recent complete episodes kept in the buffer.",
                                  (2, INT_MAX))
        resume = param("resume", False, "Go on from the newest <stem>_<n>.safetensors beside output (a "
                                        "restarted trainer): start from it and announce it.")
        self.namespaces = declare_namespaces(self, "are read (a fleet: one namespace per bridge) and the "
                                                   "checkpoint topics published")
        self.config = FitConfig(
            epochs=param("epochs", d.epochs, "FitConfig.epochs: passes over the buffered episodes per refit; "
                                             "live: from the next refit.", (1, INT_MAX)),
            batch_size=param("batch_size", d.batch_size, "FitConfig.batch_size: episodes per Adam step.",
                             (1, INT_MAX)),
            seed=param("seed", d.seed, "FitConfig.seed: batch sampling and correlation pairs.", SEED_RANGE),
            loss_steps=param("loss_steps", d.loss_steps,
                             "FitConfig.loss_steps: final steps the metric loss applies to (0: all).",
                             (0, INT_MAX)),
            phi=PhiConfig(learning_rate=param("learning_rate", d.phi.learning_rate,
                                              "FitConfig.phi.learning_rate: Adam step size of phi.",
                                              (1e-9, 10.0))),
        )
        if not output:
            raise ValueError("parameter 'output' (where checkpoints are written) is required")
        self.output = Path(output).absolute()
        self.spec = env_spec(self.env) if self.env else None
        self.start = None
        if start:
            self.start = self.load_start(start)
        else:
            self.get_logger().warning("no starting checkpoint: phi starts fresh and the outputs are "
                                      "representation-only (agent_node cannot act on them)")

        self.announced: Path | None = None
        resumed = latest_version(self.output) if resume else None
        if resumed is not None:
            for stale in remove_temporaries(self.output):
                self.get_logger().info(f"removed {stale}, the unfinished write of an earlier run")
            self.start = self.load_start(str(resumed))
            self.get_logger().info(f"resuming from {resumed}")
        self.assembler = None
        if self.spec is not None:
            self.use_spec(self.spec)
        self.buffer = deque(maxlen=self.max_episodes)
        self.since_refit = 0
        self.version = next_version(self.output)
        self.last_report = {}
        self._lock = threading.Lock()
        self._worker: threading.Thread | None = None

        # without namespaces, the node's own under relative names (remappable), as before
        sources = self.namespaces or [self.get_namespace()]

        def name(ns: str, topic: str) -> str:
            return topic_in(ns, topic) if self.namespaces else topic
        self.pub_checkpoint = [self.create_publisher(String, name(ns, "checkpoint"), qos.LATCHED_QOS)
                               for ns in sources]
        self.pub_data = [self.create_publisher(UInt8MultiArray, name(ns, "checkpoint_data"), qos.LATCHED_QOS)
                         for ns in sources]
        self.source_names: dict[str, str] = {}
        """namespace -> the source its episode events name."""
        if bags:
            self.bags = [b.strip() for b in bags.split(",") if b.strip()]
            self._worker = threading.Thread(target=self._offline, daemon=True, name="trainer-offline")
            self._worker.start()
            return
        self.subs = []
        for ns in sources:
            self.subs += [
                self.create_subscription(String, name(ns, "env_spec"), self.on_env_spec, qos.LATCHED_QOS),
                self.create_subscription(Float64MultiArray, name(ns, "observation"),
                                         partial(self.on_observation, ns), qos.STEP_QOS),
                self.create_subscription(Float64MultiArray, name(ns, "joint_action"),
                                         partial(self.on_joint_action, ns), qos.STEP_QOS),
                self.create_subscription(DiagnosticStatus, name(ns, "episode"), partial(self.on_episode, ns),
                                         qos.EVENT_QOS)]
        # episodes that completed during a fit wait for the next episode to trigger their refit; when the
        # robots have stopped (a fleet's last episodes) none comes, so the fit's end is polled here
        self.create_timer(1.0, self._refit_if_due)
        if resumed is not None:
            self.announce(resumed)
        self.get_logger().info(
            f"sources: the namespaces {', '.join(sources)}; "
            f"refit every {self.refit_every} episodes ({self.config.epochs} epochs), buffer "
            f"{self.max_episodes}, output {versioned_path(self.output, self.version)}; QoS observation/"
            f"joint_action {qos.describe(qos.STEP_QOS)}, checkpoint {qos.describe(qos.LATCHED_QOS)}")

    def load_start(self, start: str) -> tuple[dict, dict]:
        """(tensors, metadata) of a starting checkpoint, whose spec must be the trainer's (or becomes it)."""
        tensors, metadata = load_checkpoint(Path(start))
        spec = checkpoint_spec(metadata, f"checkpoint {start}")
        if self.spec is None:
            self.spec = resolve_spec(spec)
        elif spec_identity(spec) != spec_identity(spec_dict(self.spec)):
            raise CheckpointError(f"checkpoint {start} is of env spec {describe_spec(spec)}, not of env "
                                  f"{describe_spec(spec_dict(self.spec))}")
        return tensors, metadata

    # --- input ----------------------------------------------------------------------------

    def use_spec(self, spec) -> None:
        """Read the topics of ``spec`` (an EnvDescription) from now on."""
        self.spec = spec
        self.action_sizes = action_sizes(spec)  # None: discrete joint actions
        self.assembler = EpisodeAssembler(len(spec.obs_labels), action_sizes=self.action_sizes)

    def on_env_spec(self, msg: String) -> None:
        self.counters["env_specs_received"] += 1
        try:
            spec = check_spec(contract.parse_env_spec(msg.data))
        except (ContractError, SpecError) as e:
            return self._rejected("bad_spec", f"env_spec: {e}")
        if self.spec is None:
            self.use_spec(resolve_spec(spec))
            self.get_logger().info(f"env spec from the env_spec topic: {describe_spec(spec)}")
        elif spec_identity(spec) != spec_identity(spec_dict(self.spec)):
            self._rejected("wrong_spec", f"env_spec {describe_spec(spec)} is not the trainer's "
                                         f"{describe_spec(spec_dict(self.spec))}; its episodes are dropped")

    def _rejected(self, reason: str, message: str) -> None:
        self.reject(reason, message)

    def _note(self, error: str | None) -> None:
        if error:
            self.get_logger().warning(f"dropped: {error}", throttle_duration_sec=1.0)
        self._collect()

    def on_observation(self, ns: str, msg: Float64MultiArray) -> None:
        self.counters["observations_received"] += 1
        if self.assembler is None:
            return self._rejected("no_spec", "observation before the env_spec: its labels are not known yet")
        try:
            s = contract.unpack_step(msg, self.spec.obs_labels)
        except ContractError as e:
            return self._rejected(e.reason, f"observation: {e}")
        self._note(self.assembler.observation(s.episode, s.step, s.values, source=ns))

    def on_joint_action(self, ns: str, msg: Float64MultiArray) -> None:
        self.counters["joint_actions_received"] += 1
        if self.assembler is None:
            return self._rejected("no_spec", "joint_action before the env_spec: its labels are not known yet")
        try:
            s = contract.unpack_step(msg, self.spec.joint_action_labels)
        except ContractError as e:
            return self._rejected(e.reason, f"joint_action: {e}")
        if self.action_sizes is None:
            self._note(self.assembler.joint_action(s.episode, s.step, s.values[0], s.values[1], source=ns))
        else:
            split = self.action_sizes[0]
            self._note(self.assembler.joint_action(s.episode, s.step, s.values[:split], s.values[split:],
                                                   source=ns))

    def on_episode(self, ns: str, msg: DiagnosticStatus) -> None:
        self.counters["episode_events_received"] += 1
        try:
            ev = contract.parse_episode_event(msg)
        except ContractError as e:
            return self._rejected(e.reason, f"episode event: {e}")
        if self.assembler is None:
            return self._rejected("no_spec", f"episode {ev['episode']} before the env_spec: its labels are "
                                             f"not known yet")
        if ev["env"] != self.spec.name:
            return self._rejected("wrong_env", f"episode event for env {ev['env']!r}, expected "
                                               f"{self.spec.name!r}")
        source = ev["source"] or ns  # events of a bridge from before the source value: its namespace's
        known = self.source_names.setdefault(ns, source)
        if source != known:
            return self._rejected("shared_namespace", f"episode {ev['episode']} of source {source!r} on "
                                                      f"{ns}, where {known!r} publishes: steps carry no "
                                                      f"source, so each bridge needs its own namespace")
        if ev["kind"] == contract.EPISODE_START:
            self._note(self.assembler.start(ev["episode"], ev["opponent"], ev["episode_length"], source=ns))
        else:
            self._note(self.assembler.end(ev["episode"], ev["steps"], ev["status"], source=ns))

    def _collect(self) -> None:
        for episode in self.assembler.take():
            self.buffer.append(episode)
            self.since_refit += 1
            if self.namespaces:
                self.counters[f"episodes_from{episode.source}"] += 1
        if self.since_refit >= self.refit_every:
            self.maybe_refit()

    # --- fitting --------------------------------------------------------------------------

    def _refit_if_due(self) -> None:
        if self.since_refit >= self.refit_every:
            self.maybe_refit()

    def maybe_refit(self) -> None:
        if self._worker is not None and self._worker.is_alive():
            return  # the next episode, or _refit_if_due, after this fit finishes triggers the next one
        episodes = list(self.buffer)
        if len({e.label for e in episodes}) < 2:
            self.get_logger().info(f"{len(episodes)} buffered episodes of < 2 opponent labels: waiting for "
                                   f"more before refitting", throttle_duration_sec=10.0)
            return
        self.since_refit = 0
        path = versioned_path(self.output, self.version)
        self.version += 1
        self._worker = threading.Thread(target=self._refit, args=(episodes, path), daemon=True,
                                        name="trainer-fit")
        self._worker.start()

    def _refit(self, episodes, path: Path) -> None:
        log = self.get_logger()
        try:
            result = fit(episodes, self.config, start=self.start, spec=self.spec)
            sources = sorted({self.source_names.get(e.source, e.source) for e in episodes})
            written = write_checkpoint(path, result, env=self.spec.name, obs_labels=self.spec.obs_labels,
                                       representation_only=self.representation_only, sources=sources)
        except OSError as e:  # a full disk: atomic_write removed its temporary file
            self.counters["write_failed"] += 1
            log.error(f"could not write checkpoint {path} ({e.strerror or e}; "
                      f"{shutil.disk_usage(path.parent).free} bytes left on its filesystem): no file "
                      f"written; "
                      f"still announcing {self.announced or 'none yet'}")
            return
        except Exception as e:  # a failed fit must not stop the node; it is logged and counted
            self.counters["fit_failed"] += 1
            log.error(f"refit on {len(episodes)} episodes failed: {e!r}")
            return
        # the next fit starts from this one (metadata and q.* carried over)
        tensors, metadata = load_checkpoint(written)
        self.start = (tensors, metadata)
        with self._lock:
            self.counters["refits"] += 1
            self.last_report = {"loss": result.losses[-1], "correlation_before": result.correlations[0],
                                "correlation": result.correlations[-1], "episodes": len(episodes),
                                "checkpoint": str(written), "fit_s": result.wall_s,
                                "sources": ",".join(sources)}
        log.info(f"refit {self.counters['refits']}: {len(episodes)} episodes {result.episodes_per_label}, "
                 f"loss {result.losses[0]:.5f} -> {result.losses[-1]:.5f}, rank correlation with d2 "
                 f"{result.correlations[0]:.3f} -> {result.correlations[-1]:.3f} ({result.wall_s:.1f} s); "
                 f"wrote {written}")
        self.announce(written)

    def announce(self, path: Path) -> None:
        """The checkpoint's bytes, then its path and SHA-256, in every namespace: a node that has both, or the
        file with that hash, loads it."""
        data, digest = contract.checkpoint_data(Path(path).read_bytes())
        announcement = contract.checkpoint_announcement(str(path), digest)
        for pub in self.pub_data:
            pub.publish(data)
        for pub in self.pub_checkpoint:
            pub.publish(announcement)
        self.counters["checkpoints_published"] += 1
        self.announced = Path(path)

    def _offline(self) -> None:
        log = self.get_logger()
        try:
            report = fit_from_bags(self.bags, versioned_path(self.output, self.version), self.config,
                                   self.start, self.env or None, self.opponents, log=log.info,
                                   spec_name=self.spec_name or None, default_start=False,
                                   representation_only=self.representation_only)
        except Exception as e:  # reported, and the node exits with code 1
            log.error(f"offline training from {self.bags} failed: {e}")
            self.exit_code = 1
            self.done = True
            return
        with self._lock:
            self.counters["refits"] += 1
            self.last_report = {"correlation_before": report["correlations"][0],
                                "correlation": report["correlations"][-1], "checkpoint": report["checkpoint"]}
        self.announce(Path(report["checkpoint"]))
        time.sleep(1.0)  # let matched subscribers take the announcement before the publisher goes
        self.done = True

    # --- diagnostics ----------------------------------------------------------------------

    def publish_diagnostics(self) -> None:
        # the assembler's counters (episodes_complete/incomplete, its rejections) join the node's
        counters = self.counters + (self.assembler.counters if self.assembler is not None else Counter())
        counters["buffered_episodes"] = len(self.buffer)
        self.send_diagnostics(counters, f"{len(self.buffer)} episodes buffered, {counters['refits']} refits, "
                                        f"{counters['rejected']} rejected")

    def apply_parameter(self, name: str, value) -> None:
        if name == "epochs":  # read by the next refit's fit
            self.config = replace(self.config, epochs=value)
        else:
            super().apply_parameter(name, value)

    def diagnostics_extra(self) -> dict:
        with self._lock:
            return {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in self.last_report.items()}

    def destroy_node(self) -> None:
        if self._worker is not None:
            self._worker.join(timeout=30.0)  # let a running fit finish its (atomic) write
        super().destroy_node()


def build_parser() -> argparse.ArgumentParser:
    d = FitConfig()
    p = argparse.ArgumentParser(prog="trainer_node", description="Offline training of phi from bags (with "
                                "--ros-args and no --bags: the online trainer node).")
    p.add_argument("--bags", nargs="+", required=True, metavar="PATH",
                   help="bag directories, .mcap files, or folders searched for them")
    p.add_argument("--output", required=True, help="checkpoint to write (refused if it exists)")
    p.add_argument("--checkpoint", default=None,
                   help="starting checkpoint: its phi is the starting point, its policy weights (q.*; PPO's "
                        "policy.*, value.*) are kept (default: the env's shipped one; an env without one, "
                        "such as keep, starts fresh)")
    p.add_argument("--fresh", action="store_true",
                   help="start from a fresh phi: the output is representation-only (encoder_node loads it, "
                        "agent_node cannot act on it)")
    p.add_argument("--representation-only", action="store_true",
                   help="write phi, references, d2 and the spec only, no policy weights, even from a start "
                        "that has them")
    p.add_argument("--env", default=None,
                   help="the env of the bags (default: the spec the bags carry; bags recorded without one: "
                        "their episode events' env)")
    p.add_argument("--spec", default=None, metavar="NAME",
                   help="the env to fit when the bags hold several specs (each is named when they do)")
    p.add_argument("--opponents", default="train",
                   help="labels to fit on: 'train' (default), 'all', or a comma list; the others are held "
                        "out and their nearest known opponent reported")
    p.add_argument("--namespace", default=None, help="namespace of the contract topics (default: found)")
    p.add_argument("--epochs", type=int, default=d.epochs)
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--learning-rate", type=float, default=d.phi.learning_rate)
    p.add_argument("--loss-steps", type=int, default=d.loss_steps)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    return p


def offline_main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    config = FitConfig(epochs=args.epochs, batch_size=args.batch_size, seed=args.seed,
                       loss_steps=args.loss_steps, phi=PhiConfig(learning_rate=args.learning_rate))
    try:
        fit_from_bags(args.bags, Path(args.output), config, None if args.fresh else args.checkpoint, args.env,
                      args.opponents, args.namespace, args.overwrite,
                      log=lambda line: print(line, flush=True),
                      spec_name=args.spec, default_start=not args.fresh and args.checkpoint is None,
                      representation_only=args.representation_only)
    except (ValueError, CheckpointError, OSError) as e:
        print(f"trainer_node: {e}", file=sys.stderr)
        return 1
    return 0


def main(args=None) -> int:
    torch.set_num_threads(1)
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if args is None else args)
    rest = remove_ros_args(argv)[1:]
    if rest:
        return offline_main(rest)
    return run(TrainerNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
