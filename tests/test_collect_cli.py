import contextlib
import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

from helpers import wait_for

from hulc2_app.record.recovery import recover
from hulc2_app.record.schemas import FINAL_SUFFIX, PART_SUFFIX
from hulc2_app.record.summary import inspect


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


CHUNK_BYTES = 100_000  # a .part file this big has its first chunk on disk: the worker is recording


@contextlib.contextmanager
def _collecting(out: Path, minutes: float) -> Iterator[subprocess.Popen]:
    """`collect` with 2 workers in its own session (a terminal's Ctrl+C reaches its whole process group), once both
    workers are recording; whatever is left of it is killed at the end."""
    proc = subprocess.Popen([sys.executable, "-m", "hulc2_app.cli", "collect", "--minutes", str(minutes), "--workers",
                             "2", "--out", str(out), "--seed", "3"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        wait_for(lambda: len([p for p in out.glob(f"*{PART_SUFFIX}") if p.stat().st_size > CHUNK_BYTES]) == 2
                 or proc.poll() is not None, timeout=120, what="both workers recording")
        assert proc.poll() is None, proc.communicate()
        yield proc
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()


def _workers(parent: int) -> list[int]:
    """The pids of the collect workers the parent spawned (not its resource tracker)."""
    pids = []
    for entry in Path("/proc").iterdir():
        try:
            stat = (entry / "stat").read_text()
            command = (entry / "cmdline").read_bytes()
        except (OSError, ValueError):
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == parent and b"spawn_main" in command:
            pids.append(int(entry.name))
    return sorted(pids)


def test_a_worker_that_dies_ends_collect_naming_it_and_the_others_files_are_kept(tmp_path):
    with _collecting(tmp_path, minutes=1.0) as proc:  # 450 frames a worker: the survivor still plays when one dies
        workers = _workers(proc.pid)
        assert len(workers) == 2, workers
        os.kill(workers[0], signal.SIGSEGV)
        _, stderr = proc.communicate(timeout=60)
    assert proc.returncode != 0, stderr
    last = stderr.strip().splitlines()[-1]
    assert f"pid {workers[0]}" in last and "SIGSEGV" in last and "worker " in last and "Traceback" not in stderr, stderr
    finished, unfinished = list(tmp_path.glob(f"*{FINAL_SUFFIX}")), list(tmp_path.glob(f"*{PART_SUFFIX}"))
    assert len(finished) == 1 and len(unfinished) == 1, (finished, unfinished)
    assert inspect(finished[0]).frames == 450 and not inspect(finished[0]).damaged  # the survivor ran to the end
    assert unfinished[0].name in last and "hulc2-app recover" in last  # the message says how to keep it
    result = recover(unfinished[0])
    assert result.recovered and inspect(result.recovered).frames > 0


def test_ctrl_c_stops_collect_with_one_line_and_recoverable_files(tmp_path):
    with _collecting(tmp_path, minutes=20.0) as proc:  # collect runs ~100 frames/s: Ctrl+C must land mid-run
        workers = _workers(proc.pid)
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl+C: the parent and its workers
        _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in stderr, stderr
    lines = [line for line in stderr.replace("\r", "\n").splitlines() if line.strip() and not line.startswith("collect:")]
    assert len(lines) == 1 and "interrupted" in lines[0], stderr  # one line, besides the progress bar
    assert len(workers) == 2 and not any(Path(f"/proc/{pid}").exists() for pid in workers)  # none outlives it
    assert len(list(tmp_path.glob(f"*{PART_SUFFIX}"))) == 2  # `hulc2-app recover` keeps them
