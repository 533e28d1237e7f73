import json
import subprocess
import sys

from hulc2_app.record.reader import inspect


def test_collect_with_two_workers_writes_one_valid_file_each(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "hulc2_app.cli", "collect", "--minutes", "0.3", "--workers", "2", "--out", str(tmp_path),
         "--seed", "3", "--json", "--quiet"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert len(report["files"]) == 2 and report["frames"] == 270 and report["errors"] == []
    assert sorted(inspect(p).frames for p in report["files"]) == [135, 135]
    # Each task attempted is counted by name: attempts split into successes, failures and the ones play's end cut.
    per_task = report["per_task"]
    assert sum(row["attempted"] for row in per_task.values()) == report["tasks_attempted"] > 0
    assert sum(row["succeeded"] for row in per_task.values()) == report["tasks_succeeded"]
    assert all(row["attempted"] == row["succeeded"] + row["failed"] + row["cut_short"] for row in per_task.values())
    assert per_task == _merged([w["per_task"] for w in report["workers"]])
    info = json.loads(subprocess.run([sys.executable, "-m", "hulc2_app.cli", "info", report["files"][0], "--json"],
                                     capture_output=True, text=True, timeout=120).stdout)
    assert info["frames"] == 135 and not info["damaged"] and info["metadata"]["source"] == "scripted"


def _merged(tables: list[dict]) -> dict:
    out: dict = {}
    for table in tables:
        for task, row in table.items():
            for key, n in row.items():
                out.setdefault(task, {}).setdefault(key, 0)
                out[task][key] += n
    return out
