"""The Reliability table (docs/reliability.md): run the fault tests, read what each tallied, sum per fault.

Each fault test calls the ``reliability`` fixture (test/conftest.py) after its assertions with the fault, how
many instances it tried, how many the graph survived as required, and what surviving meant; pytest keeps
those in the test's junit properties. This script runs the tests with ``--junitxml``, keeps the XML as the
committed test output, and writes one row per fault: tried and survived summed over the tests (and
parametrizations) that tallied it, the tests' outcome, and what surviving meant.

Usage: python tools/reliability_report.py [--out results/reliability]   (about 10 minutes on 2 cores)
       python tools/reliability_report.py --from-xml results/reliability/junit.xml   (the table again)
"""
import argparse
import csv
import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FAULT_TESTS = ("test/test_graph.py::test_bad_input_is_counted_dropped_and_the_graph_goes_on",
               "test/test_checkpoint_trust.py", "test/test_trainer_restart.py", "test/test_bag_damage.py",
               "test/test_supervision.py", "test/test_overload.py")
COLUMNS = ("fault", "tried", "survived", "tests", "outcome", "what")


def table(xml_path: Path) -> list[dict]:
    """One row per tallied fault of a junit XML file, in the order the tests ran."""
    rows: dict[str, dict] = {}
    tests = defaultdict(set)
    for case in ET.parse(xml_path).getroot().iter("testcase"):
        failed = any(case.find(tag) is not None for tag in ("failure", "error"))
        for prop in case.iter("property"):
            if prop.get("name") != "reliability":
                continue
            tally = json.loads(prop.get("value"))
            row = rows.setdefault(tally["fault"], {"fault": tally["fault"], "tried": 0, "survived": 0,
                                                   "outcome": "passed", "what": tally["what"]})
            row["tried"] += int(tally["tried"])
            row["survived"] += int(tally["survived"])
            row["outcome"] = "failed" if failed else row["outcome"]
            tests[tally["fault"]].add(f"{case.get('classname')}.{case.get('name').split('[')[0]}")
    for fault, row in rows.items():
        row["tests"] = len(tests[fault])
    return [{c: row[c] for c in COLUMNS} for row in rows.values()]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=REPO / "results" / "reliability")
    p.add_argument("--from-xml", type=Path, help="write the table from this junit XML, running nothing")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    xml_path = args.from_xml or args.out / "junit.xml"
    rc = 0
    if args.from_xml is None:
        rc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                             f"--junitxml={xml_path}", "-o", "junit_family=xunit1", *FAULT_TESTS],
                            cwd=REPO, env=dict(os.environ)).returncode
    rows = table(xml_path)
    with open(args.out / "table.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    for row in rows:
        print(f"{row['fault']}: {row['survived']} of {row['tried']} ({row['tests']} tests, {row['outcome']})")
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
