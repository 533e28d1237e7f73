"""Per-task success of `evaluate policy --json` results, side by side, as a Markdown table (the README's).

    python benchmarks/policy_table.py "vision, handover=a.json,b.json" "state, handover=c.json"

Each column is a label and one or more result files; files of one column hold disjoint tasks (an
evaluation split over processes by --tasks) and are merged. The last row is the column's overall rate.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def merge(paths: list[str]) -> dict[str, tuple[int, int]]:
    """Task name -> (successes, trials) over the result files of one column."""
    tasks: dict[str, tuple[int, int]] = {}
    for path in paths:
        for name, task in json.loads(Path(path).read_text())["tasks"].items():
            if name in tasks:
                raise SystemExit(f"{path}: {name} is in two files of one column")
            tasks[name] = (task["successes"], task["trials"])
    return tasks


def table(columns: dict[str, dict[str, tuple[int, int]]]) -> str:
    names = list(dict.fromkeys(name for tasks in columns.values() for name in tasks))
    lines = ["| task | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for name in names:
        cells = [f"{tasks[name][0]}/{tasks[name][1]}" if name in tasks else "-" for tasks in columns.values()]
        lines.append(f"| `{name}` | " + " | ".join(cells) + " |")
    totals = []
    for tasks in columns.values():
        done, runs = sum(s for s, _ in tasks.values()), sum(t for _, t in tasks.values())
        totals.append(f"**{done}/{runs} ({100 * done / max(runs, 1):.0f}%)**")
    lines.append("| overall | " + " | ".join(totals) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("columns", nargs="+", help="LABEL=result.json[,more.json]")
    args = parser.parse_args()
    columns = {}
    for column in args.columns:
        label, _, files = column.rpartition("=")
        if not label or not files:
            raise SystemExit(f"{column!r}: give a column as LABEL=result.json[,more.json]")
        columns[label] = merge(files.split(","))
    print(table(columns))


if __name__ == "__main__":
    main()
