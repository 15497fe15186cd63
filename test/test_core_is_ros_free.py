"""The core (every module of mpr_ros except mpr_ros.nodes) imports without ROS or msg_bridge.

A subprocess installs a meta-path finder that refuses rclpy, rosidl*, std_msgs, sensor_msgs and msg_bridge,
then imports every module found under mpr_ros/ (pkgutil, so new modules are covered automatically). That
cannot see an import inside a function the import does not call, so every import statement of the core's
files, at any depth, is also read (ast) against the same blocked set.
"""
from pathlib import Path
import subprocess
import sys

from test_layers import imports, modules

REPO = Path(__file__).resolve().parents[1]
BLOCKED = {'rclpy', 'std_msgs', 'sensor_msgs', 'msg_bridge'}

CHILD = r'''
import importlib
import importlib.abc
import pkgutil
import sys
import traceback

BLOCKED = %r


def blocked(name):
    top = name.partition('.')[0]
    return top in BLOCKED or top.startswith('rosidl')


preloaded = sorted(m for m in sys.modules if blocked(m))
if preloaded:
    sys.exit(f'already imported before the blocker was installed: {preloaded}')

attempts = []


class RosBlocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if blocked(name):
            attempts.append((name, ''.join(traceback.format_stack(limit=8)[:-1])))
            raise ImportError(f'blocked ROS import in the core: {name}')
        return None


sys.meta_path.insert(0, RosBlocker())

import mpr_ros  # noqa: E402

names, failures = [], []


def walk(package):
    """pkgutil discovery of package's modules, not descending into (nor importing) mpr_ros.nodes."""
    for info in pkgutil.iter_modules(package.__path__, package.__name__ + '.'):
        if info.name == 'mpr_ros.nodes':
            continue
        names.append(info.name)
        try:
            module = importlib.import_module(info.name)
        except BaseException:
            failures.append((info.name, traceback.format_exc()))
            continue
        if info.ispkg:
            walk(module)


names.append('mpr_ros')
walk(mpr_ros)
print('imported:', ' '.join(names))
print('from:', mpr_ros.__file__)
for name, stack in attempts:
    print(f'--- ROS import attempted: {name}\n{stack}')
for name, tb in failures:
    print(f'--- import of {name} failed:\n{tb}')
sys.exit(1 if attempts or failures else 0)
''' % (BLOCKED,)


def blocked(name):
    top = name.partition('.')[0]
    return top in BLOCKED or top.startswith('rosidl')


def test_core_imports_with_ros_blocked():
    proc = subprocess.run([sys.executable, '-c', CHILD], cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, f'{proc.stdout}\n{proc.stderr}'
    assert 'imported: mpr_ros' in proc.stdout
    # the source tree was tested, not some installed copy
    assert str(REPO / 'mpr_ros') in proc.stdout


def test_no_import_statement_of_the_core_names_ros():
    found = modules(REPO)
    core = {n: p for n, p in found.items() if n.startswith('mpr_ros') and not n.startswith('mpr_ros.nodes')}
    bad = [f'{path.relative_to(REPO)}:{line}: {target}' for name, path in sorted(core.items())
           for target, line in imports(path, name, found) if blocked(target)]
    assert not bad, 'the core imports ROS or msg_bridge:\n' + '\n'.join(bad)
