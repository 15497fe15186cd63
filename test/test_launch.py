"""The launcher (mpr_ros.nodes.launch): real node processes; a finished run and a Ctrl-C leave no process
behind."""
import re
import signal
import subprocess
import sys
import threading
import time

import pytest
from conftest import gone, graph_env, started_pids
from mpr_ros.nodes.trace import CRITICAL_PATH, ENV, HOPS, hop_gaps, hop_table, read_notes


def test_launcher_runs_episodes_to_completion_and_leaves_no_child(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mpr_ros.nodes.launch", "--episodes", "3", "--ns",
                           "/t_launch"], cwd=tmp_path, env={**graph_env(71), ENV: str(tmp_path / "trace")},
                          capture_output=True, text=True, timeout=240)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    pids = started_pids(out)
    assert set(pids) == {"encoder_node", "agent_node", "simulator_bridge"}, out
    assert all(gone(pid) for pid in pids.values()), out
    episodes = re.findall(r"\[monitor\] episode (\d+) vs d=0.5: return (-?[\d.]+), "
                          r"nearest known opponent (\S+)", out)
    assert [e for e, _, _ in episodes] == ["0", "1", "2"], out
    assert "[launch] bridge done" in out and "[launch] 3 episodes, mean return" in out
    assert "[simulator_bridge]" in out and "[encoder_node]" in out  # logs forwarded with a prefix
    # MPR_TRACE: each node noted every step's hand-offs, and they follow the lockstep's causal order
    notes = read_notes(tmp_path / "trace")
    steps = {(e, t) for e in range(3) for t in range(25)}
    hops = {name: hop_gaps(notes, hop) for hop in HOPS for name in [hop[0]]}
    finals = {(e, 25) for e in range(3)}  # encoded, never answered
    for name in CRITICAL_PATH:
        assert steps <= set(hops[name]) <= steps | finals, name
        assert min(hops[name].values()) >= 0, (name, min(hops[name].values()))
    for e, t in steps:
        assert sum(hops[name][(e, t)] for name in CRITICAL_PATH) == pytest.approx(hops["whole step"][(e, t)])
    assert [row["steps"] for row in hop_table(notes)] == [75] * len(HOPS)


def test_sigint_mid_run_stops_every_node_cleanly(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "mpr_ros.nodes.launch", "--episodes", "0", "--ns",
                             "/t_sigint"], cwd=tmp_path, env=graph_env(72), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    lines = []
    deadline = time.monotonic() + 180
    for line in proc.stdout:
        lines.append(line)
        if "[monitor] episode 1 " in line or time.monotonic() > deadline:
            break
    assert any("[monitor] episode 1 " in x for x in lines), "".join(lines)
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=60)
    out = "".join(lines) + rest
    assert proc.returncode == 0, out
    assert "stopped by SIGINT" in out
    pids = started_pids(out)
    assert len(pids) == 3 and all(gone(pid) for pid in pids.values()), out
    for name in pids:
        assert f"[launch] {name}: exit code 0" in out, out


class DiagnosticsProbe:
    """This test's own node: the latest counters of one node's status on /diagnostics."""

    def __init__(self, domain: int, name: str):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor

        from msg_bridge.contract import parse_counters
        from msg_bridge.qos import DIAGNOSTICS_QOS

        self.rclpy, self.ctx = rclpy, rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("diagnostics_probe", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.last = None

        def on_diagnostics(msg):
            for status in msg.status:
                if status.name == name:
                    self.last = parse_counters(status)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, DIAGNOSTICS_QOS)

    def spin(self, seconds: float) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def test_composed_encoder_and_agent_play_as_the_separate_nodes_do(tmp_path):
    """--compose: encoder_node and agent_node in one process give the in-process evaluation's returns, and
    the readout, with the same node names; the representation goes from one to the other in-process."""
    import torch

    from mpr_ros.policy import SHIPPED_CHECKPOINT, load_learner
    from mpr_ros.simulation import Simulation, evaluate_in_process

    episodes = 4
    agent_counters = []
    with DiagnosticsProbe(73, "/t_compose/agent_node") as probe:
        proc = subprocess.Popen([sys.executable, "-m", "mpr_ros.nodes.launch", "--compose", "--episodes",
                                 str(episodes), "--ns", "/t_compose", "--seed", "0"], cwd=tmp_path,
                                env=graph_env(73), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)
        reader = threading.Thread(target=lambda: agent_counters.append(proc.communicate(timeout=240)[0]))
        reader.start()
        while reader.is_alive():
            probe.spin(0.1)
        reader.join()
        counters = probe.last
    out = agent_counters[0]
    assert proc.returncode == 0, out
    # the encoder hands each observation and representation to agent_node in-process; the DDS copies are
    # not read again
    assert counters, "no diagnostics of the composed agent_node"
    for kind in ("observation", "representation"):
        assert counters[f"{kind}s_in_process"] > 0, counters
        assert counters[f"{kind}s_received"] == counters[f"{kind}s_in_process"], counters
        assert counters.get(f"duplicate_{kind}s", 0) == 0, counters
    pids = started_pids(out)
    assert set(pids) == {"encoder_agent", "simulator_bridge"}, out
    assert all(gone(pid) for pid in pids.values()), out
    assert "[t_compose.encoder_node]" in out and "[t_compose.agent_node]" in out, out
    readouts = re.findall(r"\[monitor\] episode (\d+) vs d=0.5: return (-?[\d.]+), nearest known opponent "
                          r"(\S+)", out)
    assert [int(e) for e, _, _ in readouts] == list(range(episodes)), out
    torch.set_num_threads(1)
    learner, _ = load_learner(SHIPPED_CHECKPOINT)
    reference = evaluate_in_process(learner, Simulation("push", "test", 0), episodes)
    assert [float(r) for _, r, _ in readouts] == pytest.approx(reference, abs=5e-4)
