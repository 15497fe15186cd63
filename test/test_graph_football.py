"""The graph runs 1v1 Football: simulator_bridge with the football env and pool shooters as opponents,
through the same topic contract, with the same returns as the in-process evaluation of the same checkpoint,
seed and opponents (lockstep: exact); bad actions are dropped and counted; an unknown shooter id, a damaged
pool file and a missing extra stop the bridge with one clear error and exit code 1; the launcher runs it.

Marked ``football``; skipped without the extra unless MPR_FOOTBALL_REQUIRED=1. The pool is a tiny one of
the test shooters pi_3..pi_9 trained here (one collection each), the ego a freshly initialised PPO+MPR-NoRS.
"""
import re
import subprocess
import sys

import pytest
import torch
from std_msgs.msg import Float64MultiArray

from conftest import HIDE_GFOOTBALL, needs_gfootball
from football_helpers import damaged_pool, make_ego_checkpoint, make_pool
from msg_bridge.contract import pack_step
from msg_bridge.qos import EVENT_QOS, STEP_QOS
from mpr_ros.nodes import launch
from mpr_ros.checkpoint import load_checkpoint
from mpr_ros.envs import football
from mpr_ros.envs.builtin import SHIPPED_FOOTBALL_CHECKPOINT
from mpr_ros.policy import load_learner
from mpr_ros.simulation import Simulation, evaluate_in_process
from test_graph import Listener, run_graph
from conftest import REPO, gone, graph_env, start_node, started_pids, stop_all

pytestmark = [pytest.mark.football, needs_gfootball]
EPISODES = 3
SEED = 5
DOMAIN = 83  # 83..86: this module's graphs (the other graph tests draw theirs from 61..94 by pid)
LENGTH = football.FootballConfig().episode_steps


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """(pool of pi_3..pi_9, ego checkpoint, the in-process returns and opponents of SEED's episodes)."""
    tmp = tmp_path_factory.mktemp("graph_football")
    pool = make_pool(tmp / "pool", range(3, 10))
    ckpt = make_ego_checkpoint(tmp / "ego.safetensors", pool)
    torch.set_num_threads(1)  # as the nodes: the bridge's shooters and the agent's policy, one thread
    learner, _ = load_learner(ckpt, "football")
    return pool, ckpt, *played_in_process(learner, Simulation("football", "test", SEED, pool=pool), EPISODES)


def played_in_process(learner, sim, episodes: int) -> tuple[list[float], list[str]]:
    """The returns and the shooters of ``episodes`` in-process episodes of ``sim`` (closed after)."""
    returns, opponents = [], []
    for _ in range(episodes):
        returns += evaluate_in_process(learner, sim, 1)
        opponents.append(sim.opponent.label)
    sim.close()
    return returns, opponents


def test_graph_runs_football_and_agrees_with_in_process_evaluation(setup, tmp_path):
    pool, ckpt, reference, opponents = setup
    args = ["-p", "env:=football", "-p", f"checkpoint:={ckpt}"]
    injected = []

    def bad_actions(listener):
        """For the first step: out of range, not an integer, two values: dropped and counted (as out of
        range, wrong labels, or for a step that is no longer current), and the graph goes on."""
        pub = listener.node.create_publisher(Float64MultiArray, "action", EVENT_QOS)
        listener.spin_until(lambda: pub.get_subscription_count() >= 1, 10, "the bridge's action subscription")
        for msg in (pack_step(0, 0, ("action",), [12.0]), pack_step(0, 0, ("action",), [2.5]),
                    pack_step(0, 0, ("action_x", "action_y"), [1.0, 2.0])):
            pub.publish(msg)
            injected.append(msg)
    bridge_args = ["-p", "env:=football", "-p", "opponents:=test", "-p", f"seed:={SEED}",
                   "-p", f"pool:={pool}"]
    listener, diag, _ = run_graph(tmp_path, 0, ns="/football", episodes=EPISODES, domain=DOMAIN,
                                  bridge=bridge_args,
                                  encoder=args, agent=args, during=bad_actions)
    ends = sorted(listener.ends, key=lambda e: e["episode"])
    assert [e["status"] for e in ends] == ["complete"] * EPISODES
    assert [e["return"] for e in ends] == reference  # exact: lockstep, same seeds, same float32 nets
    assert [e["opponent"] for e in ends] == opponents and set(opponents) <= {f"pi_{i}" for i in range(3, 10)}
    assert {e["env"] for e in ends} == {"football"}
    assert listener.obs == EPISODES * (LENGTH + 1)
    assert diag["encoder_node"]["observations_processed"] == EPISODES * (LENGTH + 1)
    assert diag["agent_node"]["actions_published"] == EPISODES * LENGTH
    assert diag["agent_node"]["rejected"] == 0 and diag["encoder_node"]["rejected"] == 0
    bridge = listener.diag["/football/simulator_bridge"][1]
    assert bridge["rejected"] == len(injected) and bridge["actions_accepted"] == EPISODES * LENGTH
    log = (tmp_path / "graph.log").read_text()
    assert "env football, opponents ['pi_3', 'pi_4', 'pi_5', 'pi_6', 'pi_7', 'pi_8', 'pi_9']" in log


def test_bridge_drops_and_counts_bad_actions_for_the_current_step(setup, tmp_path):
    """The test is the agent: every bad action is for the step the bridge waits on, so each is rejected
    for what it is (not for its step); the good one after them is played."""
    pool = setup[0]
    ns = "/football_bad"
    listener = Listener(ns, DOMAIN + 1)
    keys = []
    listener.node.create_subscription(Float64MultiArray, "observation",
                                      lambda m: keys.append((int(m.data[0]), int(m.data[1]))), STEP_QOS)
    pub = listener.node.create_publisher(Float64MultiArray, "action", EVENT_QOS)
    log = open(tmp_path / "bridge.log", "w")
    bridge = start_node("simulator_bridge", ns, ["-p", "env:=football", "-p", "opponents:=3",
                                                 "-p", f"pool:={pool}", "-p", "episodes:=1",
                                                 "-p", "min_subscribers:=1", "-p", "action_timeout:=60.0"],
                        DOMAIN + 1, log)
    try:
        listener.spin_until(lambda: (0, 0) in keys, 90, "the first observation")
        nan = pack_step(0, 0, ("action",), [0.0])
        nan.data[2] = float("nan")
        for msg in (pack_step(0, 0, ("action",), [12.0]), pack_step(0, 0, ("action",), [-1.0]),
                    pack_step(0, 0, ("action",), [2.5]), pack_step(0, 0, ("action", "extra"), [1.0, 2.0]),
                    pack_step(0, 0, ("force_x", "force_y"), [1.0, 0.0]), nan,
                    pack_step(0, 0, ("action",), [3.0])):
            pub.publish(msg)
        listener.spin_until(lambda: (0, 1) in keys, 30, "the observation after the good action")
        d = listener.fresh_diag(f"{ns}/simulator_bridge")
    finally:
        listener.close()
        stop_all([bridge])
        log.close()
    assert d["rejected_action_out_of_range"] == 3, d
    assert d["rejected_wrong_labels"] == 2 and d["rejected_non_finite"] == 1, d
    assert d["rejected"] == 6 and d["actions_accepted"] == 1 and d["episodes_started"] == 1, d
    text = (tmp_path / "bridge.log").read_text()
    assert "dropped (action_out_of_range): expected an integer action in 0..11, got 12.0" in text
    assert "got 2.5" in text and "Traceback" not in text


def test_unknown_shooter_damaged_pool_and_missing_extra_stop_the_bridge_with_one_error(setup, tmp_path):
    pool = setup[0]
    bad = damaged_pool(pool, tmp_path / "bad_pool")
    cases = {
        "42": (pool, r"unknown shooter id 42 in opponents '42': the pool has shooters 0\.\.9; "
                     r"expected 'train'"),
        "1": (pool, rf"shooter id 1 is not in the pool {pool} \(it holds 3, 4, 5, 6, 7, 8, 9; make one with"),
        "3": (bad, r"shooter pi_3 of the pool .*shooter_3\.safetensors is not a readable safetensors file"
                   r".*expected a shooter file"),
        "4": (bad, r"shooter_4\.safetensors is not a football shooter \(kind 'football_pool_goalkeeper', "
                   r"expected 'football_shooter'\)"),
    }
    ros_args = ["--ros-args", "-r", "__ns:=/football_err", "-p", "env:=football",
                "-p", "startup_timeout:=5.0"]
    procs = {o: subprocess.Popen([sys.executable, "-m", "mpr_ros.nodes.simulator_bridge", *ros_args,
                                  "-p", f"opponents:={o}", "-p", f"pool:={p}"], cwd=REPO,
                                 env=graph_env(DOMAIN + 2), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 text=True)
             for o, (p, _) in cases.items()}
    hidden = HIDE_GFOOTBALL + ("import runpy\n"
                               f"sys.argv = ['simulator_bridge', *{ros_args + ['-p', 'opponents:=3']!r}]\n"
                               "runpy.run_module('mpr_ros.nodes.simulator_bridge', run_name='__main__')\n")
    procs["no gfootball"] = subprocess.Popen([sys.executable, "-c", hidden], cwd=REPO,
                                             env=graph_env(DOMAIN + 2), stdout=subprocess.PIPE,
                                             stderr=subprocess.STDOUT, text=True)
    cases["no gfootball"] = (None, r"needs the football extra .*Install it from the repository root with: "
                                   + re.escape(football.INSTALL_COMMAND))
    for name, proc in procs.items():
        out, _ = proc.communicate(timeout=120)
        errors = [line for line in out.splitlines() if "[ERROR]" in line]
        assert proc.returncode == 1, (name, out)
        assert len(errors) == 1 and re.search(cases[name][1], errors[0]), (name, out)
        assert "cannot start env football" in errors[0] and "Traceback" not in out, (name, out)


def test_launcher_refuses_what_football_cannot_do(setup, tmp_path, capsys, monkeypatch):
    pool, ckpt = setup[0], setup[1]

    def refused(*argv):
        with pytest.raises(SystemExit) as exc:
            launch.main(list(argv))
        assert exc.value.code == 2
        return capsys.readouterr().err

    fb = ["--env", "football", "--checkpoint", str(ckpt)]
    assert "--pool is the football shooter pool" in refused("--pool", str(pool))
    assert "is not a folder" in refused(*fb, "--pool", str(tmp_path / "missing"))
    for name in ("gfootball", "gfootball.env", "gfootball_engine"):
        monkeypatch.setitem(sys.modules, name, None)
    # with a checkpoint, and as scripts/demo --env football runs it (the shipped one)
    demo = ["--opponents", "test", "--episodes", "10", "--env", "football"]
    for argv in ([*fb, "--pool", str(pool)], demo):
        with pytest.raises(SystemExit) as exc:  # one line, not the usage: the code is the message
            launch.main(argv)
        message = str(exc.value.code)
        assert "needs the football extra" in message and football.INSTALL_COMMAND in message, argv
        assert "\n" not in message, message


def test_the_football_demo_runs_the_shipped_goalkeeper_and_agrees_with_in_process_evaluation():
    """``scripts/demo --env football``: no checkpoint or pool given, the goalkeeper Football ships with
    (mpr_ros/data/README.md) against the shipped pool's test shooters; the monitor prints the returns of
    its in-process evaluation on the same seed, exactly."""
    proc = subprocess.run(["bash", str(REPO / "scripts" / "demo"), "--env", "football", "--episodes", "2",
                           "--seed", str(SEED), "--ns", "/football_demo"], cwd=REPO,
                          env=graph_env(DOMAIN + 3), capture_output=True, text=True, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    assert f"checkpoint {SHIPPED_FOOTBALL_CHECKPOINT}" in out, out[-3000:]
    torch.set_num_threads(1)
    learner, _ = load_learner(SHIPPED_FOOTBALL_CHECKPOINT, "football")
    reference, opponents = played_in_process(learner, Simulation("football", "test", SEED), 2)
    episodes = re.findall(r"\[monitor\] episode (\d+) vs (pi_\d): return (-?[\d.]+)", out)
    assert [(int(e), o, float(r)) for e, o, r in episodes] == list(zip(range(2), opponents, reference)), out


def test_mpr_graph_runs_football(setup, tmp_path):
    """The README's command: the monitor prints the same returns as the in-process evaluation."""
    pool, ckpt, reference, opponents = setup
    proc = subprocess.run([sys.executable, "-m", "mpr_ros.nodes.launch", "--env", "football",
                           "--checkpoint", str(ckpt), "--pool", str(pool), "--opponents", "test",
                           "--seed", str(SEED), "--episodes", "2", "--ns", "/football_launch"],
                          cwd=tmp_path, env=graph_env(DOMAIN + 2), capture_output=True, text=True,
                          timeout=240)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    pids = started_pids(out)
    assert set(pids) == {"encoder_node", "agent_node", "simulator_bridge"}, out
    assert all(gone(pid) for pid in pids.values()), out
    episodes = re.findall(r"\[monitor\] episode (\d+) vs (pi_\d): return (-?[\d.]+), nearest known opponent "
                          r"(\S+)", out)
    played = [(int(e), o, float(r)) for e, o, r, _ in episodes]
    assert played == list(zip(range(2), opponents, reference)), out
    assert {n for *_, n in episodes} <= {"pi_0", "pi_1", "pi_2", "unknown"}


def test_mpr_graph_trains_the_goalkeepers_phi_online(setup, tmp_path):
    """mpr_graph --env football --train: trainer_node refits the goalkeeper's GRU phi on the live episodes
    (symmetric KL over 12 x 11 joint-action tables), writes a checkpoint that keeps the policy, and the
    encoder switches to it at an episode start."""
    pool, ckpt = setup[0], setup[1]
    proc = subprocess.run([sys.executable, "-m", "mpr_ros.nodes.launch", "--env", "football",
                           "--checkpoint", str(ckpt), "--pool", str(pool), "--opponents", "test",
                           "--seed", str(SEED), "--episodes", "7", "--train", "--refit-every", "4",
                           "--epochs", "2", "--train-output", str(tmp_path / "phi.safetensors"),
                           "--ns", "/football_train"],
                          cwd=tmp_path, env=graph_env(DOMAIN + 3), capture_output=True, text=True,
                          timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert re.search(r"refit 1: 4 episodes .* wrote \S+phi_1\.safetensors", out), out
    assert "now encoding with" in out and "phi_1.safetensors" in out, out
    _, metadata = load_checkpoint(tmp_path / "phi_1.safetensors")
    assert metadata["spec"]["name"] == "football" and not metadata.get("representation_only")
    learner, _ = load_learner(tmp_path / "phi_1.safetensors", "football")  # agent_node can act on it
    assert learner.phi is not None
