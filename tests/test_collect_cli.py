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
    info = json.loads(subprocess.run([sys.executable, "-m", "hulc2_app.cli", "info", report["files"][0], "--json"],
                                     capture_output=True, text=True, timeout=120).stdout)
    assert info["frames"] == 135 and not info["damaged"] and info["metadata"]["source"] == "scripted"
