"""A user's env from a module under test/ (user_envs.py, a PettingZoo ParallelEnv mpr_ros has never seen)
through bridge, bag, trainer and encoder with no change to mpr_ros (issue 12, part 6, third bullet).

1. ``mpr_graph --env pettingzoo --factory user_envs:make_corridor ... --record BAG``: simulator_bridge,
   agent_node (the user's random ego) and the recorder as processes over DDS; the bag carries the spec.
2. ``trainer_node --bags BAG --fresh``: phi fitted from the bag's spec alone (representation-only).
3. encoder_node started with only ``-p checkpoint:=``, beside a bridge and agent_node on the same env; a
   listener in the test process gets one representation per observation, labelled z_0.., and readings
   among the bag's opponents, which name each episode's opponent.

And the tag study's summary recomputed from its per-seed rows (tools/tag_study.py's ``summarize``).
Graphs on ROS_DOMAIN_ID 210..214 (this module's own), localhost discovery.
"""
import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from msg_bridge.bag import read_spec
from msg_bridge.contract import EPISODE_END, parse_episode_event, parse_nearest_opponent, unpack_step
from msg_bridge.qos import EVENT_QOS, STEP_QOS
from mpr_ros.checkpoint import load_checkpoint
from mpr_ros.envs import env_names
from mpr_ros.policy import load_encoder
from conftest import stop_all

REPO = Path(__file__).resolve().parents[1]
TEST = Path(__file__).resolve().parent
DOMAIN = 210 + os.getpid() % 5  # 210..214: this module's own
NS = "/corridor"
OPPONENTS = ("user_envs:left", "user_envs:stay", "user_envs:right")
LABELS = ("left", "stay", "right")
ENV = ["--env", "pettingzoo", "--factory", "user_envs:make_corridor", "--ego", "ego", "--opponent", "rival",
       "--name", "corridor"]
NODE_ENV = ["-p", "env:=pettingzoo", "-p", "factory:=user_envs:make_corridor", "-p", "ego:=ego",
            "-p", "opponent:=rival", "-p", "name:=corridor"]
LIVE_EPISODES = 6
STEPS = 8  # Corridor's max_cycles


def _env():
    env = dict(os.environ)
    # the user's module is importable as a user's would be: on PYTHONPATH, not inside mpr_ros
    env.update(ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([str(REPO), str(TEST), env.get("PYTHONPATH", "")]
                                          ).rstrip(os.pathsep))
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    return env


def _run(cmd, log, timeout):
    with open(log, "w") as f:
        proc = subprocess.run(cmd, cwd=REPO, env=_env(), stdout=f, stderr=subprocess.STDOUT, timeout=timeout)
    assert proc.returncode == 0, f"{cmd[2]} exited with {proc.returncode}:\n{log.read_text()[-3000:]}"
    return log.read_text()


def _node(name, args, log):
    return subprocess.Popen([sys.executable, "-m", f"mpr_ros.nodes.{name}", "--ros-args", "-r",
                             f"__ns:={NS}", *args], cwd=REPO, env=_env(), stdout=log,
                            stderr=subprocess.STDOUT,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def test_a_user_env_from_test_goes_through_bridge_bag_trainer_and_encoder(tmp_path):
    assert "corridor" not in env_names()  # registered only by the nodes, from the factory's import path
    bag, phi = tmp_path / "bag", tmp_path / "phi.safetensors"
    _run([sys.executable, "-m", "mpr_ros.nodes.launch", *ENV, "--opponents", ",".join(OPPONENTS),
          "--policy", "user_envs:RandomEgo", "--episodes", "45", "--seed", "1", "--ns", NS,
          "--record", str(bag)],
         tmp_path / "record.log", 180)
    spec = read_spec(bag).spec
    assert spec["name"] == "corridor" and spec["episode_length"] == STEPS
    assert spec["obs_labels"] == [f"obs_{i}" for i in range(6)] and spec["learner"] == "dqn"
    assert (spec["action_space"]["kind"], spec["action_space"]["n"]) == ("discrete", 3)

    text = _run([sys.executable, "-m", "mpr_ros.nodes.trainer_node", "--bags", str(bag), "--output", str(phi),
                 "--fresh", "--opponents", "all", "--epochs", "40", "--seed", "0"],
                tmp_path / "trainer.log", 180)
    report = json.loads(phi.with_suffix(".json").read_text())
    assert report["env"] == "corridor" and report["representation_only"] is True, text[-2000:]
    assert sorted(report["opponents"]) == sorted(LABELS) and report["bags"][0]["episodes"] == 45
    # a plumbing test: how well phi fits Corridor is not asserted (no distribution over seeds is measured)
    assert len(report["correlations"]) >= 2 and all(math.isfinite(c) for c in report["correlations"])
    _, metadata = load_checkpoint(phi)
    assert metadata["spec"]["name"] == "corridor" and metadata["representation_only"] is True
    dim = int(metadata["dqn"]["embedding_dim"])

    log = open(tmp_path / "nodes.log", "w")
    procs = [_node("encoder_node", ["-p", f"checkpoint:={phi}"], log),
             _node("agent_node", [*NODE_ENV, "-p", "policy:=user_envs:RandomEgo", "-p", "seed:=5"], log)]
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    node = Node("corridor_listener", namespace=NS, context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    reps, readings, ended = {}, {}, {}

    def on_episode(msg):
        ev = parse_episode_event(msg)
        if ev["kind"] == EPISODE_END:
            ended[ev["episode"]] = ev["opponent"]

    node.create_subscription(Float64MultiArray, "representation",
                             lambda m: reps.__setitem__(unpack_step(m).key, unpack_step(m)), STEP_QOS)
    node.create_subscription(DiagnosticStatus, "nearest_opponent",
                             lambda m: readings.__setitem__((r := parse_nearest_opponent(m)).episode, {
                                 **readings.get(r.episode, {}), r.step: r.opponent}), STEP_QOS)
    node.create_subscription(DiagnosticStatus, "episode", on_episode, EVENT_QOS)
    observations = {}
    obs_sub = node.create_subscription(Float64MultiArray, "observation",
                                       lambda m: observations.__setitem__(unpack_step(m).key, unpack_step(m)),
                                       STEP_QOS)

    def spin_until(cond, timeout, what):
        deadline = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < deadline, f"timed out waiting for {what}:\n" + \
                (tmp_path / "nodes.log").read_text()[-3000:]
            executor.spin_once(timeout_sec=0.05)

    try:
        spin_until(lambda: node.count_publishers(f"{NS}/representation") >= 1
                   and node.count_publishers(f"{NS}/action") >= 1, 90, "encoder_node and agent_node")
        # the bridge waits for encoder, agent and this listener on observation and episode
        procs.append(_node("simulator_bridge", [*NODE_ENV, "-p", f"opponents:={','.join(OPPONENTS)}",
                                                "-p", f"episodes:={LIVE_EPISODES}", "-p", "seed:=7",
                                                "-p", "min_subscribers:=3"], log))
        assert obs_sub is not None
        # every message the assertions read: topics arrive in no fixed order across subscriptions
        spin_until(lambda: len(ended) == LIVE_EPISODES and all(
            STEPS in readings.get(e, {}) for e in range(LIVE_EPISODES))
            and len(observations) == len(reps) == LIVE_EPISODES * (STEPS + 1), 90,
            "the live episodes' readings, observations and representations")
        assert procs[-1].wait(timeout=30) == 0
    finally:
        stop_all(procs)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        log.close()

    assert len(reps) == LIVE_EPISODES * (STEPS + 1)
    z_labels = {r.labels for r in reps.values()}
    assert len(z_labels) == 1 and all(x == f"z_{i}" for i, x in enumerate(next(iter(z_labels))))
    assert len(next(iter(z_labels))) == dim
    assert {o for r in readings.values() for o in r.values()} <= set(LABELS)
    assert {e: len(r) for e, r in readings.items()} == {e: STEPS + 1 for e in range(LIVE_EPISODES)}
    # what encoder_node published is phi of the checkpoint stepped over the bridge's observations, exactly
    encoder, _ = load_encoder(phi)
    for e in range(LIVE_EPISODES):
        encoder.reset()
        for t in range(STEPS + 1):
            assert np.array_equal(encoder.step(observations[(e, t)].values).astype(np.float64),
                                  reps[(e, t)].values), (e, t)
    text = (tmp_path / "nodes.log").read_text()
    assert "representation only" in text and "env spec 'corridor'" in text


def test_the_tag_study_summary_is_recomputed_from_its_rows(tmp_path):
    sys.path.insert(0, str(REPO / "tools"))
    try:
        import tag_study
    finally:
        sys.path.remove(str(REPO / "tools"))
    held = REPO / "results" / "tag_study"
    rows = {k: list(csv.DictReader(open(held / f"{k}.csv"))) for k in tag_study.KINDS
            if (held / f"{k}.csv").is_file()}
    assert rows, "results/tag_study has no rows"
    for k in rows:
        shutil.copy(held / f"{k}.csv", tmp_path / f"{k}.csv")
    summary = tag_study.summarize(tmp_path)
    # the committed summary is the one its rows give
    assert (tmp_path / "summary.csv").read_text() == (held / "summary.csv").read_text()
    assert (tmp_path / "summary.md").read_text() == (held / "summary.md").read_text()
    for kind, kind_rows in rows.items():
        by = {s["figure"]: s for s in summary if s["kind"] == kind}
        after = [float(r["corr_after"]) for r in kind_rows]
        assert by["corr_after"]["seeds"] == len(kind_rows)
        assert abs(by["corr_after"]["mean"] - sum(after) / len(after)) < 1e-4
        assert by["corr_after"]["min"] == min(after) and by["corr_after"]["max"] == max(after)
        live = sum(int(r[f"held_live_{x}"]) for r in kind_rows for x in tag_study.READOUTS)
        assert live == sum(int(r["held_live_episodes"]) for r in kind_rows)
        assert sum(by[f"held_live_{x}"]["majority_seeds"] for x in tag_study.READOUTS) == len(kind_rows)
    # a row changed changes the summary: it is computed, not copied
    first = next(iter(rows))
    changed = [dict(r) for r in rows[first]]
    changed[0]["corr_after"] = "0.9999"
    with open(tmp_path / f"{first}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(changed[0]))
        w.writeheader()
        w.writerows(changed)
    again = {s["figure"]: s for s in tag_study.summarize(tmp_path) if s["kind"] == first}
    assert again["corr_after"]["max"] == 0.9999
