"""The fleet soak's 60 s version (bench/fleet_soak.py; its 10-minute run is in docs/benchmarks.md): four
robots into one recorder and one online trainer lose no message, every complete episode is assembled from the
bag, and the last refit holds all four robots' episodes. Memory growth is judged by the long run only: in 60 s
the trainer's buffer is still filling."""
import csv
import subprocess
import sys

from conftest import REPO, graph_env

DOMAIN = 232  # this module's own
ROBOTS = 4


def test_four_robots_for_a_minute_lose_nothing(tmp_path):
    out = tmp_path / "soak"
    proc = subprocess.run(
        [sys.executable, str(REPO / "bench" / "fleet_soak.py"), "--robots", str(ROBOTS), "--episodes", "40",
         "--refit-every", "40", "--sample-every", "2", "--max-growth", "100", "--domain", str(DOMAIN),
         "--out", str(out)],
        cwd=REPO, env=graph_env(DOMAIN), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    rows = list(csv.DictReader(open(out / "summary.csv")))
    robots = {f"/soak/robot{i + 1}" for i in range(ROBOTS)}
    per_topic = [r for r in rows if r["robot"]]
    assert {r["robot"] for r in per_topic} == robots
    for r in per_topic:
        if r["published"]:  # the bridges' topics and the episodes: what was sent is in the bag
            assert int(r["published"]) == int(r["bagged"]) > 0 and int(r["lost"]) == 0, r
        else:  # encoder_node's and agent_node's: the bag holds what an independent receiver got
            assert int(r["received_here"]) == int(r["bagged"]) > 0, r
        assert r["keys_equal"] in ("", "True"), r
    episodes = [r for r in per_topic if r["topic"].startswith("episodes complete")]
    assert len(episodes) == ROBOTS and all(int(r["bagged"]) == 40 for r in episodes), episodes
    run = rows[-1]
    assert run["topic"] == "run" and all(ns in run["lost"] for ns in robots), run
    assert int(run["bagged"].split()[-1]) >= 1  # refits
