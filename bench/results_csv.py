"""The one way the benches keep their figures: rows appended to a CSV, the header written with the first."""
import csv
from pathlib import Path


def append_rows(path: Path, rows: list[dict]) -> None:
    """Append rows (dicts with the same keys) to path, creating it and its folder with a header if new."""
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not path.exists()
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        if new:
            writer.writeheader()
        writer.writerows(rows)
