"""msg_bridge.bag reads a bag's episodes without torch or the learner (mpr_ros.fit, mpr_ros.learners).

A subprocess installs a meta-path finder that refuses them, as test_core_is_ros_free refuses rclpy, then
loads the episodes of the committed bags/ and prints what it got.
"""
import json
from pathlib import Path
import subprocess
import sys

REPO = Path(__file__).resolve().parents[1]

CHILD = r'''
import importlib.abc
import json
import sys

BLOCKED = ('torch', 'mpr_ros.fit', 'mpr_ros.learners')


class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if any(name == b or name.startswith(b + '.') for b in BLOCKED):
            raise ImportError(f'blocked: reading a bag imports {name}')
        return None


sys.meta_path.insert(0, Blocker())

from msg_bridge.bag import load_episodes  # noqa: E402

found = load_episodes(['bags/'], env='push')
labels = {}
for e in found.episodes:
    labels[e.label] = labels.get(e.label, 0) + 1
print(json.dumps({'bags': len(found.bags), 'failures': [str(p) for p, _ in found.failures],
                  'episodes': len(found.episodes), 'labels': labels,
                  'type': type(found.episodes[0]).__module__, 'steps': found.episodes[0].obs.shape[0] - 1,
                  'loaded': sorted(m for m in sys.modules if m.partition('.')[0] in ('torch', 'mpr_ros'))}))
'''


def test_bag_episodes_load_with_torch_blocked():
    proc = subprocess.run([sys.executable, '-c', CHILD], cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.splitlines()[-1])
    assert got['bags'] == 2 and not got['failures'], got
    assert got['episodes'] == 210 and got['labels'] == {'d=0.1': 55, 'd=0.3': 49, 'd=0.75': 45, 'd=1': 51,
                                                        'd=0.5': 10}, got
    assert got['type'] == 'mpr_ros.episodes' and got['steps'] > 0
    assert got['loaded'] == ['mpr_ros', 'mpr_ros.episodes'], got
