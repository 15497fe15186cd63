"""flake8 over the package, tests, benchmarks and tools (config: setup.cfg [flake8], max-line-length 110)."""
from pathlib import Path
import subprocess
import sys

REPO = Path(__file__).resolve().parents[1]
TARGETS = ['setup.py', 'mpr_ros', 'msg_bridge', 'test', 'bench', 'tools']


def test_flake8():
    targets = [t for t in TARGETS if (REPO / t).exists()]
    proc = subprocess.run([sys.executable, '-m', 'flake8', *targets], cwd=REPO, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, f'flake8 found problems:\n{proc.stdout}{proc.stderr}'
