"""The pinned sets and setup.py's ranges agree, and the venv that runs the tests holds its set's pins.

requirements.txt is the main set (numpy 2.x, the ROS wheels of PyPI). requirements-jazzy-apt.txt is what pip
adds on a ROS 2 Jazzy install from apt: the same pins without the ROS wheels and colcon, at numpy 1.26.4.
requirements-numpy126.txt is that set with the ROS wheels of PyPI, the second venv in which CI runs the unit
tests (`MPR_VENV=numpy126 scripts/test --fast`).
"""
from __future__ import annotations

import ast
import importlib.metadata
from pathlib import Path
import re
import sys

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version
import pytest

REPO = Path(__file__).resolve().parents[1]
# The ROS wheels and colcon: on a ROS install from apt these come from apt, not pip.
FROM_APT = {"ros-jazzy-rclpy", "ros-jazzy-common-interfaces", "colcon-common-extensions"}
NUMPY_OF_APT = "1.26.4"  # Ubuntu 24.04's python3-numpy, which ROS 2 Jazzy's apt packages are built against


def pins(name: str) -> dict[str, str]:
    """{canonical name: version} of a requirements file, following its `-r` lines; every line an exact pin."""
    found = {}
    for line in (REPO / name).read_text().splitlines():
        line = line.split("#")[0].strip()
        if not line:
            continue
        if line.startswith("-r"):
            found.update(pins(line[2:].strip()))
            continue
        req = Requirement(line)
        spec = list(req.specifier)
        assert len(spec) == 1 and spec[0].operator == "==", \
            f"{name}: {line!r} is not an exact pin (NAME==VERSION)"
        found[canonicalize_name(req.name)] = spec[0].version
    return found


def test_the_apt_set_is_the_main_set_at_apts_numpy():
    main = pins("requirements.txt")
    assert main["numpy"] != NUMPY_OF_APT and Version(main["numpy"]).major == 2
    at_126 = {**main, "numpy": NUMPY_OF_APT}
    assert pins("requirements-numpy126.txt") == at_126
    assert pins("requirements-jazzy-apt.txt") == {k: v for k, v in at_126.items() if k not in FROM_APT}


def install_requires() -> list[Requirement]:
    """setup.py's install_requires, read from its source (running setup.py would run setup())."""
    for node in ast.walk(ast.parse((REPO / "setup.py").read_text())):
        if isinstance(node, ast.keyword) and node.arg == "install_requires":
            return [Requirement(r) for r in ast.literal_eval(node.value)]
    raise AssertionError("setup.py has no install_requires")


@pytest.mark.parametrize("name", ["requirements.txt", "requirements-numpy126.txt"])
def test_setup_py_admits_each_pinned_set(name):
    """numpy's range holds 1.26.4 and 2.x, and every other range holds both sets' pins."""
    pinned = pins(name)
    for req in install_requires():
        version = pinned.get(canonicalize_name(req.name))
        assert version is not None, f"setup.py requires {req.name}, which {name} does not pin"
        assert req.specifier.contains(version), f"setup.py's {req} refuses {name}'s {req.name}=={version}"


def venv_requirements() -> str | None:
    """The requirements file of the repo's venv this test runs in (.venv, .venv-NAME), or None elsewhere."""
    prefix = Path(sys.prefix)
    match = re.fullmatch(r"\.venv(?:-(\w+))?", prefix.name)
    if prefix.parent != REPO or not match:
        return None
    return f"requirements-{match[1]}.txt" if match[1] else "requirements.txt"


@pytest.mark.skipif(venv_requirements() is None, reason="not run in the repo's .venv or .venv-NAME")
def test_this_venv_holds_its_pins():
    """What pip installed is what the venv's file pins (torch's +cpu label aside): an extra or a later install
    that moved numpy, say, would test another set than the one named."""
    name = venv_requirements()
    wrong = {}
    for dist, pinned in pins(name).items():
        installed = Version(importlib.metadata.version(dist))
        if installed.public != Version(pinned).public:
            wrong[dist] = f"{installed} installed, {pinned} pinned"
    assert not wrong, f"{sys.prefix} does not hold the pins of {name}: {wrong}"
