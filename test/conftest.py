"""What the test modules share: the kind of each module, the football gate, and the graph tests' helpers.

Every module of test/ is of one kind, a marker given to each of its tests, so that a run can say what it runs
(`scripts/test -m graph`; `scripts/test --fast` is `-m unit`):

- unit: plain pytest on the ROS-free core and the message layer, no node processes, no training runs;
- graph: nodes started as separate processes over DDS, checked by what arrives on the topics;
- bag: bags written and read back with independent readers (rosbags, the mcap library, Foxglove's readers);
- study: learning runs and fits whose statistics are held to measured thresholds;
- package: the ament package itself (package.xml against the imports, a colcon build).

A test of another kind than its module's says so with its own marker (a learning run in a unit module is
``@pytest.mark.study``). A module that is in no kind fails the collection, naming the file, so a new module is
classified when it is added. Tests marked ``football`` need the football extra: they skip without it, unless
MPR_FOOTBALL_REQUIRED=1 (CI), where a missing gfootball fails them.
"""
from __future__ import annotations

import importlib.util
import json
import os
import re
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

REPO = Path(__file__).resolve().parents[1]

KINDS = {
    "unit": ("test_adapter", "test_assembly", "test_buffer", "test_checkpoint_trust", "test_contract",
             "test_core_is_ros_free",
             "test_distance", "test_dqn", "test_encoder", "test_envs", "test_flake8", "test_football",
             "test_football_simulation", "test_keep_env", "test_keep_simulation", "test_launch_file",
             "test_layers", "test_node_parameters",
             "test_oracle", "test_parallel_env", "test_push_env", "test_readme_results",
             "test_representation", "test_requirements", "test_reproduction", "test_simulation", "test_spec",
             "test_study_config", "test_thresholds"),
    "graph": ("test_adapter_graph", "test_fleet_graph", "test_fleet_netns", "test_fleet_soak",
              "test_graph", "test_graph_football", "test_graph_keep", "test_graph_pettingzoo",
              "test_launch", "test_lifecycle", "test_overload", "test_params_graph", "test_recorder",
              "test_recorder_stall",
              "test_spec_graph",
              "test_supervision", "test_trainer_online", "test_trainer_online_keep", "test_trainer_restart",
              "test_user_env"),
    "bag": ("test_bag", "test_bag_append", "test_bag_damage", "test_bag_foxglove", "test_bag_without_torch"),
    "study": ("test_fit", "test_fit_keep", "test_football_pool", "test_keep_study", "test_study",
              "test_study_shared"),
    "package": ("test_package",),
}
KIND_OF = {module: kind for kind, modules in KINDS.items() for module in modules}

FOOTBALL_REQUIRED = os.environ.get("MPR_FOOTBALL_REQUIRED", "") not in ("", "0")
try:
    import gfootball.env  # noqa: F401
    HAVE_GFOOTBALL = True
except ImportError:
    HAVE_GFOOTBALL = False
needs_gfootball = pytest.mark.skipif(
    not HAVE_GFOOTBALL and not FOOTBALL_REQUIRED,
    reason="football extra not installed (scripts/football-install); MPR_FOOTBALL_REQUIRED=1 makes this a "
           "failure")
RAY_REQUIRED = os.environ.get("MPR_RAY_REQUIRED", "") not in ("", "0")
HAVE_RAY = importlib.util.find_spec("ray") is not None  # not imported: every session would pay for it
needs_ray = pytest.mark.skipif(
    not HAVE_RAY and not RAY_REQUIRED,
    reason="ray not importable: the ray extra is not installed (MPR_EXTRAS=ray source scripts/venv.sh); "
           "MPR_RAY_REQUIRED=1 makes this a failure")
TENSORBOARD_REQUIRED = os.environ.get("MPR_TENSORBOARD_REQUIRED", "") not in ("", "0")
needs_tensorboard = pytest.mark.skipif(
    importlib.util.find_spec("tensorboard") is None and not TENSORBOARD_REQUIRED,
    reason="the tensorboard extra is not installed (MPR_EXTRAS=tensorboard source scripts/venv.sh); "
           "MPR_TENSORBOARD_REQUIRED=1 makes this a failure")
HIDE_GFOOTBALL = ("import sys\n"
                  "for name in ('gfootball', 'gfootball.env', 'gfootball_engine'):\n"
                  "    sys.modules[name] = None  # import of a None entry raises ImportError\n")


def pytest_configure(config):
    for kind in KINDS:
        config.addinivalue_line("markers", f"{kind}: a test of kind {kind} (test/conftest.py)")
    config.addinivalue_line("markers", "football: needs the football extra (scripts/football-install)")


GRAPH_RERUNS = int(os.environ.get("MPR_GRAPH_RERUNS", "0") or 0)
"""Reruns of a failed graph test (pytest-rerunfailures; .ci/run sets 1, as ROS 2's CI retests): node
processes on a loaded 2-core machine wait for DDS discovery, whose timing no test controls. Each rerun is
reported (-rR), and a test that fails every time fails the run."""


def pytest_collection_modifyitems(config, items):
    unclassified = set()
    for item in items:
        module = Path(str(item.fspath)).stem
        kind = KIND_OF.get(module)
        if kind is None:
            unclassified.add(module)
            continue
        if not any(item.get_closest_marker(k) for k in KINDS):  # a test may name its own kind
            item.add_marker(kind)
        if GRAPH_RERUNS and item.get_closest_marker("graph"):
            item.add_marker(pytest.mark.flaky(reruns=GRAPH_RERUNS))
    if unclassified:
        raise pytest.UsageError(f"test modules in no kind of test/conftest.py KINDS: {sorted(unclassified)}")


# ---------------------------------------------------------------- node processes of the graph tests

def graph_env(domain: int) -> dict:
    """A node process's environment: its own ROS domain, localhost discovery, this checkout importable."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    return env


def _default_signals():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_process(args, domain: int, log) -> subprocess.Popen:
    """python ``args`` in domain ``domain``, its output to ``log``, with SIGINT at its default action."""
    return subprocess.Popen([sys.executable, *args], cwd=REPO, env=graph_env(domain), stdout=log,
                            stderr=subprocess.STDOUT, preexec_fn=_default_signals)


def start_node(name: str, ns: str, extra, domain: int, log) -> subprocess.Popen:
    """The node module ``mpr_ros.nodes.<name>`` as its own process under namespace ``ns``."""
    return start_process(["-m", f"mpr_ros.nodes.{name}", "--ros-args", "-r", f"__ns:={ns}", *extra],
                         domain, log)


def spin_until(executor, cond, timeout: float, what: str) -> None:
    """Spin ``executor`` until ``cond()``; AssertionError naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        executor.spin_once(timeout_sec=0.05)


def spin_for(executor, seconds: float) -> None:
    """Spin ``executor`` for ``seconds``, whatever arrives."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)


def stop_all(procs) -> None:
    """SIGINT to every process still running, then SIGKILL to those not gone within 10 s."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + 10
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def started_pids(output: str) -> dict:
    """{node: pid} of the launcher's "[launch] started NODE (pid N)" lines."""
    found = re.finditer(r"\[launch\] started (\w+) \(pid (\d+)\)", output)
    return {m.group(1): int(m.group(2)) for m in found}


def gone(pid: int) -> bool:
    """No such process (the launcher reaped it) and nothing left in its process group."""
    try:
        os.kill(pid, 0)
        return False
    except ProcessLookupError:
        pass
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pid:  # pgrp: something the node started outlived it
            return False
    return True


@pytest.fixture
def reliability(record_property):
    """``tally(fault, tried, survived, what)``: one row of the Reliability table (docs/reliability.md), kept
    in the test's junit properties; tools/reliability_report.py runs the fault tests and sums the rows per
    fault. A test tallies after its assertions, so a row is only there when what it claims held."""
    def tally(fault: str, tried: int, survived: int, what: str) -> None:
        record_property("reliability", json.dumps({"fault": fault, "tried": tried, "survived": survived,
                                                   "what": what}))
    return tally
