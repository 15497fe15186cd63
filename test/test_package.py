"""The ament_python package contract: colcon builds it, `ros2 run mpr_ros study` would find it.

There is no `ros2` CLI in the pip-wheel stack, so the contract `ros2 run` relies on is checked directly:
the ament index marker, share/mpr_ros/package.xml and the executable under lib/mpr_ros/.
"""
import ast
import functools
import importlib
import importlib.metadata
import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import sys
import sysconfig
import time
import xml.etree.ElementTree as ET

import pytest

REPO = Path(__file__).resolve().parents[1]
CODE = ('mpr_ros', 'msg_bridge')  # what the package installs: its run-time imports are the exec_depends

# How each third-party module the code imports is installed. A ROS package is recognised by its wheel's
# distribution (ros-<name>, the inner names of the ros-jazzy-* wheels) or by this list of known ROS
# packages (for a ROS install without those wheels); it is its own rosdep key.
KNOWN_ROS = {'rclpy', 'rcl_interfaces', 'ament_index_python', 'std_msgs', 'diagnostic_msgs', 'rosgraph_msgs',
             'builtin_interfaces', 'rosidl_adapter', 'sensor_msgs', 'geometry_msgs', 'rosidl_runtime_py',
             'rosbag2_py', 'launch', 'launch_ros', 'tf2_ros'}
# Python libraries with a Debian rosdep key.
DEBIAN_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'sklearn': 'python3-sklearn',
               'matplotlib': 'python3-matplotlib', 'tqdm': 'python3-tqdm', 'yaml': 'python3-yaml'}
# Deliberately pip-only (package.xml's comment says why and must name each; module -> pip name).
PIP_ONLY = {'torch': 'torch', 'gymnasium': 'gymnasium', 'pettingzoo': 'pettingzoo', 'mpe2': 'mpe2',
            'mcap': 'mcap', 'safetensors': 'safetensors', 'zstandard': 'zstandard', 'lz4': 'lz4',
            'ot': 'POT', 'gfootball': 'gfootball', 'gfootball_engine': 'gfootball', 'ray': 'ray'}


def code_imports(repo=REPO):
    """{top-level module: files importing it} over every import (module level, in functions, in try) of
    the installed packages, without the standard library and the packages themselves."""
    out = {}
    # and the launch files setup.py installs to share/mpr_ros/launch
    files = [p for top in CODE for p in sorted((repo / top).rglob('*.py'))] + sorted(repo.glob('launch/*.py'))
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                module = name.split('.')[0]
                if module not in sys.stdlib_module_names and module not in CODE:
                    out.setdefault(module, set()).add(str(path.relative_to(repo)))
    return out


@functools.lru_cache(maxsize=None)
def _distributions():
    return importlib.metadata.packages_distributions()


def is_ros(module):
    dists = _distributions().get(module, [])
    return module in KNOWN_ROS or 'ros-' + module.replace('_', '-') in dists


def schema_packages():
    """The ROS packages whose installed .msg files msg_bridge.bag reads for the recorded types' schemas
    (the types and every dependency), and whose Python message classes it imports by name."""
    from msg_bridge.bag.schema import message_definition
    from msg_bridge.contract import TOPIC_TYPES
    out = {}
    for type_name in sorted(set(TOPIC_TYPES.values())):
        text = message_definition(type_name)
        for pkg in {type_name.split('/')[0], *re.findall(r'^MSG: (\w+)/', text, re.MULTILINE)}:
            out.setdefault(pkg, set()).add(f'msg_bridge/bag/schema.py (schema of {type_name})')
    # the typed topics of the adapter configs the package installs: adapter_node imports their classes by name
    import yaml
    for path in sorted((REPO / 'config').glob('*.yaml')):
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
        for type_name in sorted(set((data or {}).get('topics', {}).values()) if 'observation' in (data or {})
                                else ()):
            text = message_definition(type_name)
            for pkg in {type_name.split('/')[0], *re.findall(r'^MSG: (\w+)/', text, re.MULTILINE)}:
                out.setdefault(pkg, set()).add(f'config/{path.name} (adapter topic type {type_name})')
    return out


def expected_exec_depends(imports):
    """{rosdep key: why}, from the code's imports and the bag schemas; raises on an unclassified import."""
    unclassified = sorted(m for m in imports if not is_ros(m) and m not in DEBIAN_KEYS and m not in PIP_ONLY)
    assert not unclassified, (
        'imports that test/test_package.py does not know how to install: '
        + '; '.join(f'{m} ({", ".join(sorted(imports[m]))})' for m in unclassified)
        + '. Classify each: a ROS package (KNOWN_ROS), a Debian key (DEBIAN_KEYS, and an exec_depend in '
          'package.xml) or pip-only (PIP_ONLY, and named in package.xml\'s comment).')
    keys = {}
    for module, files in imports.items():
        key = module if is_ros(module) else DEBIAN_KEYS.get(module)
        if key:
            keys.setdefault(key, set()).update(f'import {module} in {f}' for f in files)
    for pkg, why in schema_packages().items():
        keys.setdefault(pkg, set()).update(why)
    return keys


def _colcon():
    exe = Path(sys.executable).parent / 'colcon'
    if exe.exists():
        return str(exe)
    found = shutil.which('colcon')
    assert found, 'colcon not found: install colcon-common-extensions (requirements.txt) into the venv'
    return found


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    """colcon build into a temporary workspace; nothing lands in the repo (build/, install/, log/)."""
    ws = tmp_path_factory.mktemp('colcon_ws')
    before = {p.name for p in REPO.iterdir()}
    cmd = [
        _colcon(), '--log-base', str(ws / 'log'), 'build',
        '--base-paths', str(REPO), '--packages-select', 'mpr_ros',
        '--build-base', str(ws / 'build'), '--install-base', str(ws / 'install'),
        '--event-handlers', 'console_direct+',
    ]
    proc = subprocess.run(cmd, cwd=ws, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f'colcon build failed:\n{proc.stdout}\n{proc.stderr}'
    new = {p.name for p in REPO.iterdir()} - before
    assert not new & {'build', 'install', 'log'}, f'colcon build wrote into the repo: {sorted(new)}'
    return ws / 'install' / 'mpr_ros'


def _installed_env(prefix):
    """The environment `source install/setup.bash` gives: ament prefix and the install's site-packages."""
    env = dict(os.environ)
    site = sysconfig.get_path('purelib', vars={'base': str(prefix), 'platbase': str(prefix)})
    env['AMENT_PREFIX_PATH'] = str(prefix)
    env['PYTHONPATH'] = site
    return env, Path(site)


def test_install_layout(install):
    study = install / 'lib' / 'mpr_ros' / 'study'
    assert study.is_file(), f'missing {study}'
    assert os.access(study, os.X_OK), f'{study} is not executable'
    nodes = ('simulator_bridge', 'encoder_node', 'agent_node', 'encoder_agent', 'trainer_node', 'recorder')
    for node in nodes:
        exe = install / 'lib' / 'mpr_ros' / node
        assert os.access(exe, os.X_OK), f'`ros2 run mpr_ros {node}` would not find {exe}'
    assert (install / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'mpr_ros').is_file()
    assert (install / 'share' / 'mpr_ros' / 'package.xml').is_file()
    assert (install / 'share' / 'mpr_ros' / 'launch' / 'graph.launch.py').is_file()
    # every env's shipped checkpoint, as a share/ file and as the package data the nodes default to
    site = _installed_env(install)[1]
    for name in ('push_mpr_nors', 'keep_ppo_mpr_nors', 'football_ppo_mpr_nors'):
        assert (install / 'share' / 'mpr_ros' / 'checkpoints' / f'{name}.safetensors').is_file(), name
        assert (site / 'mpr_ros' / 'data' / f'{name}.safetensors').is_file(), name


def test_ament_index_finds_installed_package(install):
    env, site = _installed_env(install)
    code = ('from ament_index_python.packages import get_package_prefix, get_package_share_directory\n'
            'import mpr_ros, msg_bridge\n'
            "print(get_package_prefix('mpr_ros'))\n"
            "print(get_package_share_directory('mpr_ros'))\n"
            'print(mpr_ros.__file__)\n'
            'print(msg_bridge.__file__)\n')
    proc = subprocess.run([sys.executable, '-c', code], env=env, cwd=install,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    prefix, share, core, bridge = proc.stdout.split()
    assert Path(prefix) == install
    assert Path(share) == install / 'share' / 'mpr_ros'
    # the installed copy is complete: both top-level packages come from install/, not from the source tree
    assert Path(core).is_relative_to(site), core
    assert Path(bridge).is_relative_to(site), bridge


def test_installed_study_runs(install):
    """What `ros2 run mpr_ros study --help` runs. Needs mpr_ros/study.py with a main()."""
    env, _ = _installed_env(install)
    study = install / 'lib' / 'mpr_ros' / 'study'
    proc = subprocess.run([str(study), '--help'], env=env, cwd=install,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f'{study} --help exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}'
    assert '--preset' in proc.stdout


def _package_xml():
    return ET.parse(REPO / 'package.xml').getroot()


def test_package_xml():
    root = _package_xml()
    assert root.tag == 'package' and root.get('format') == '3'
    assert root.findtext('name') == 'mpr_ros'
    assert root.findtext('version') == '0.1.0'
    assert root.findtext('license') == 'Apache-2.0'
    assert root.findtext('export/build_type') == 'ament_python'
    assert 'python3-pytest' in {e.text.strip() for e in root.findall('test_depend')}


def test_exec_depends_are_what_the_code_imports():
    """package.xml's exec_depends = the rosdep keys of mpr_ros/'s and msg_bridge/'s imports (ROS packages
    and Debian python3-* keys) plus the packages of the bag schemas: nothing missing, nothing unused."""
    declared = {e.text.strip() for e in _package_xml().findall('exec_depend')}
    expected = expected_exec_depends(code_imports())
    missing = sorted(set(expected) - declared)
    unused = sorted(declared - set(expected))
    assert not missing and not unused, (
        'package.xml does not match the code:\n'
        + ''.join(f'  missing <exec_depend>{k}</exec_depend>: {"; ".join(sorted(expected[k]))}\n'
                  for k in missing)
        + ''.join(f'  unused <exec_depend>{k}</exec_depend>: nothing in {" or ".join(CODE)} imports it\n'
                  for k in unused))


def test_pip_only_imports_are_named_in_package_xml():
    """Each pip-only module the code imports is named in package.xml's comment on the undeclared deps."""
    comments = ' '.join(re.findall(r'<!--(.*?)-->', (REPO / 'package.xml').read_text(), re.DOTALL))
    unnamed = sorted({PIP_ONLY[m] for m in code_imports() if m in PIP_ONLY
                      and not re.search(rf'\b{re.escape(PIP_ONLY[m])}\b', comments)})
    assert not unnamed, f'package.xml\'s comment on the pip-only dependencies does not name {unnamed}'


def _ros_exec_depends():
    root = _package_xml()
    keys = (e.text.strip() for e in root.findall('exec_depend'))
    return sorted(k for k in keys if not k.startswith('python3-'))


LAUNCH_ONLY = {'launch', 'launch_ros'}
"""exec_depends only launch/graph.launch.py imports: not on PyPI, so not in this venv (`ros2 launch` is a full
ROS install's)."""


def test_launch_only_depends_are_the_launch_files_alone():
    imports = code_imports()
    assert {m for m, files in imports.items() if all(f.startswith('launch/') for f in files)} == LAUNCH_ONLY


@pytest.mark.parametrize('pkg', sorted(set(_ros_exec_depends()) - LAUNCH_ONLY))
def test_ros_exec_depend_importable(pkg):
    """Each ROS package named in exec_depend imports in this venv (message packages via their .msg)."""
    importlib.import_module(pkg + '.msg' if pkg.endswith(('_msgs', '_interfaces')) else pkg)


def test_the_derivation_catches_a_new_import(tmp_path):
    """The test of the test: a new ROS import shows up as a missing key, an unknown one as unclassified."""
    for top in CODE:
        shutil.copytree(REPO / top, tmp_path / top, ignore=shutil.ignore_patterns('__pycache__', 'data'))
    probe = tmp_path / 'mpr_ros' / 'probe.py'
    probe.write_text('def f():\n    from sensor_msgs.msg import Image\n    import yaml.constructor\n')
    keys = expected_exec_depends(code_imports(tmp_path))
    assert 'sensor_msgs' in keys and 'import sensor_msgs in mpr_ros/probe.py' in keys['sensor_msgs']
    probe.write_text('import requests\n')
    with pytest.raises(AssertionError, match=r'requests \(mpr_ros/probe.py\).*Classify'):
        expected_exec_depends(code_imports(tmp_path))


def test_installed_encoder_node_starts_and_publishes(install):
    """What `ros2 run mpr_ros encoder_node` runs: the colcon-installed executable, found through the
    ament prefix, answers an episode_start and an observation with a representation."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    from msg_bridge.contract import episode_event, pack_step, unpack_step
    from msg_bridge.qos import EVENT_QOS, STEP_QOS
    from mpr_ros.envs.push import EGO_OBS_LABELS

    exe = install / 'lib' / 'mpr_ros' / 'encoder_node'
    assert os.access(exe, os.X_OK), f'missing or not executable: {exe}'
    env, _ = _installed_env(install)
    domain = str(40 + os.getpid() % 20)
    env.update(ROS_DOMAIN_ID=domain, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    node_proc = subprocess.Popen([str(exe), '--ros-args', '-r', '__ns:=/pkgtest'], env=env, cwd=install,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    old_domain = os.environ.get('ROS_DOMAIN_ID')
    os.environ['ROS_DOMAIN_ID'] = domain
    rclpy.init()
    try:
        node = rclpy.create_node('package_probe', namespace='/pkgtest')
        got = []
        episode_pub = node.create_publisher(DiagnosticStatus, 'episode', EVENT_QOS)
        obs_pub = node.create_publisher(Float64MultiArray, 'observation', STEP_QOS)
        node.create_subscription(Float64MultiArray, 'representation', got.append, STEP_QOS)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        deadline = time.monotonic() + 60
        while (obs_pub.get_subscription_count() < 1 or episode_pub.get_subscription_count() < 1
               or node.count_publishers('representation') < 1) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert node_proc.poll() is None, node_proc.stdout.read()
        time.sleep(0.5)  # let discovery settle on the node's side
        episode_pub.publish(episode_event('episode_start', 0, 'd=0.5', 'push', 25))
        obs_pub.publish(pack_step(0, 0, EGO_OBS_LABELS, [0.5, -0.2, 0.1, 0.3, 0.0, 0.0]))
        while not got and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert got, 'no representation from the installed encoder_node'
        step = unpack_step(got[0])
        assert step.key == (0, 0) and step.values.shape == (32,)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
        if old_domain is None:
            os.environ.pop('ROS_DOMAIN_ID', None)
        else:
            os.environ['ROS_DOMAIN_ID'] = old_domain
        node_proc.send_signal(signal.SIGINT)
        try:
            node_proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            node_proc.kill()
            node_proc.wait()
    assert node_proc.returncode == 0, node_proc.stdout.read()
