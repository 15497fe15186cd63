"""A fleet across machines: two robots in network namespaces of their own, the trainer in this one.

The test makes the network itself (it must run as root): a Linux bridge here and, per robot, a network
namespace joined to it by a veth pair, as two machines on one switch would be. Each robot runs its lockstep
graph (``mpr_graph`` without a trainer: bridge, encoder_node, agent_node) inside its namespace, where only
its own loopback and its end of the veth exist; the trainer runs here with ``namespaces`` set to both. DDS
discovery is what a real fleet sets: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (multicast stays on each
machine's loopback) and ``ROS_STATIC_PEERS`` naming the other machines' addresses (unicast to them only), so
the trainer's traffic to the robots can only go over their veth links. The namespaces and links are removed
at the end, also when the test fails.
"""
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO, graph_env, start_node, stop_all
from mpr_ros.checkpoint import load_checkpoint

DOMAIN = 231  # this module's own
EPISODES = 8
ROBOTS = ("/fleet/robot1", "/fleet/robot2")


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


class Network:
    """A bridge in this namespace with address .1 of a private /24; robot i in network namespace ns[i] at
    .(10 + i + 1), joined to the bridge by the veth pair (link[i] here, eth0 there)."""

    def __init__(self, robots: int):
        tag = os.getpid() % 100000
        octet = 100 + os.getpid() % 100  # two runs at once on one machine do not share a subnet
        self.bridge, self.prefix = f"brmpr{tag}", f"10.{octet}.77"
        self.ns = [f"mpr_r{i + 1}_{tag}" for i in range(robots)]
        self.link = [f"vmr{i + 1}_{tag}" for i in range(robots)]
        self.here = f"{self.prefix}.1"
        self.addresses = [f"{self.prefix}.{11 + i}" for i in range(robots)]

    def create(self):
        _ip("link", "add", self.bridge, "type", "bridge")
        _ip("addr", "add", f"{self.here}/24", "dev", self.bridge)
        _ip("link", "set", self.bridge, "up")
        for ns, link, address in zip(self.ns, self.link, self.addresses):
            _ip("netns", "add", ns)
            _ip("link", "add", link, "type", "veth", "peer", "name", "eth0", "netns", ns)
            _ip("link", "set", link, "master", self.bridge, "up")
            _ip("-n", ns, "addr", "add", f"{address}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")

    def remove(self):
        for ns, link in zip(self.ns, self.link):
            _ip("link", "del", link, check=False)
            _ip("netns", "del", ns, check=False)
        _ip("link", "del", self.bridge, check=False)

    def received_bytes(self, i: int) -> int:
        """Bytes that came in here over robot i's link."""
        return int(Path(f"/sys/class/net/{self.link[i]}/statistics/rx_bytes").read_text())


@pytest.fixture
def network():
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2's ip: the test makes network namespaces")
    net = Network(len(ROBOTS))
    try:
        net.create()
    except subprocess.CalledProcessError as e:
        net.remove()
        pytest.skip(f"cannot make network namespaces here ({' '.join(e.cmd)}: {e.stderr.strip()})")
    try:
        yield net
    finally:
        net.remove()


def robot_graph(net: Network, i: int, log) -> subprocess.Popen:
    """mpr_graph of robot i inside its network namespace, its bridge waiting for the trainer too."""
    env = graph_env(DOMAIN)
    env["ROS_STATIC_PEERS"] = net.here
    return subprocess.Popen(
        ["ip", "netns", "exec", net.ns[i], sys.executable, "-m", "mpr_ros.nodes.launch", "--ns", ROBOTS[i],
         "--opponents", "train", "--seed", str(i + 1), "--episodes", str(EPISODES), "--no-monitor",
         "--min-subscribers", "3", "--record-timeout", "240"],
        cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT, text=True)


def written_sources(out: Path) -> list:
    """The sources of every checkpoint the trainer has written beside ``out``."""
    paths = sorted(out.parent.glob(f"{out.stem}_*.safetensors"))
    return [load_checkpoint(p)[1].get("sources") for p in paths]


def test_robots_on_two_machines_feed_the_trainer_on_a_third(network, tmp_path, monkeypatch):
    """Each robot's bridge finds the trainer across its link, plays every episode, and the trainer's refits
    hold both robots' episodes; what reached the trainer came in over the two veth links."""
    out = tmp_path / "train" / "phi.safetensors"
    monkeypatch.setenv("ROS_STATIC_PEERS", ";".join(network.addresses))
    before = [network.received_bytes(i) for i in range(len(ROBOTS))]
    log_path = tmp_path / "netns.log"
    with open(log_path, "w") as log:
        trainer = start_node("trainer_node", "/fleet", [
            "-p", f"namespaces:={','.join(ROBOTS)}", "-p", f"output:={out}", "-p", "refit_every:=8",
            "-p", "epochs:=1", "-p", f"checkpoint:={REPO / 'mpr_ros/data/push_mpr_nors.safetensors'}"],
            DOMAIN, log)
        robots = [robot_graph(network, i, log) for i in range(len(ROBOTS))]
        try:
            for robot in robots:
                robot.wait(timeout=300)
            deadline = time.monotonic() + 120  # the last refit's write
            while time.monotonic() < deadline and list(ROBOTS) not in written_sources(out):
                time.sleep(0.5)
        finally:
            stop_all([trainer, *robots])
    text = log_path.read_text()
    assert [r.returncode for r in robots] == [0, 0], text[-4000:]
    sources = written_sources(out)
    assert list(ROBOTS) in sources, (sources, text[-4000:])
    # thousands of observation messages each; only DDS discovery without the robots' steps would be a few kB
    assert all(network.received_bytes(i) - before[i] > 200_000 for i in range(len(ROBOTS))), text[-4000:]
