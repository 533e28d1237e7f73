"""`hulc2-app collect`: scripted play recorded to MCAP by parallel worker processes.

Each worker owns one environment and writes one file; the parent only shows progress. Workers end
with the parent, however it ends (on Linux: the parent-death signal, SIGTERM), and nothing else
outlives it: progress goes through a queue the workers inherit, not a Manager's server process. A
worker that dies leaves its file with the in-progress suffix, every second of it fsync'ed, which
recovery (`hulc2-app recover`, or the app at start-up) turns into a valid recording.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from hulc2_app.config import SimConfig

MAX_WORKERS = 64  # one process, one simulator and one file each; more is a typo, not a machine
_PR_SET_PDEATHSIG = 1  # linux/prctl.h
_progress = None  # the worker's end of the parent's progress queue (set by _init_worker)


@dataclass
class WorkerResult:
    worker: int
    path: str | None
    frames: int
    bytes: int
    tasks_attempted: int
    tasks_succeeded: int
    blocks_lost: list[str]
    seconds: float
    error: str | None = None
    per_task: dict[str, dict[str, int]] = field(default_factory=dict)  # PlayReport.per_task()


@dataclass
class CollectReport:
    workers: list[WorkerResult] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def frames(self) -> int:
        return sum(w.frames for w in self.workers)

    def per_task(self) -> dict[str, dict[str, int]]:
        """Every worker's attempts, successes, failures and attempts cut short by play's end, per task (by name)."""
        out: dict[str, dict[str, int]] = {}
        for w in self.workers:
            for task, counts in w.per_task.items():
                row = out.setdefault(task, dict.fromkeys(counts, 0))
                for key, n in counts.items():
                    row[key] += n
        return dict(sorted(out.items()))

    def to_dict(self, control_hz: float) -> dict:
        simulated = self.frames / control_hz
        size = sum(w.bytes for w in self.workers)
        return {
            "files": [w.path for w in self.workers if w.path],
            "frames": self.frames,
            "simulated_minutes": simulated / 60,
            "wall_seconds": self.seconds,
            "real_time_factor": simulated / self.seconds if self.seconds else 0.0,
            "megabytes": size / 1e6,
            "megabytes_per_minute": size / 1e6 / (simulated / 60) if simulated else 0.0,
            "tasks_attempted": sum(w.tasks_attempted for w in self.workers),
            "tasks_succeeded": sum(w.tasks_succeeded for w in self.workers),
            "blocks_lost": sum(len(w.blocks_lost) for w in self.workers),
            "per_task": self.per_task(),
            "errors": [w.error for w in self.workers if w.error],
            "workers": [w.__dict__ for w in self.workers],
        }


def _init_worker(parent: int, progress) -> None:
    """Pool initializer: keep the progress queue and die with the parent.

    SIGTERM keeps its default action, so a worker whose parent died stops at once and leaves its
    `.mcap.part` as a crash would (complete chunks up to the last second; recovery keeps them).
    """
    global _progress
    _progress = progress
    if sys.platform.startswith("linux"):
        # Sent when the thread that started this process ends: the thread that created the pool (here,
        # the parent's main thread) or, for a replacement of a crashed worker, the pool's own handler
        # thread, which lives as long as the pool. Either way, the parent's end.
        if ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if os.getppid() != parent:  # the parent died before the signal was armed: nobody would send it
        raise SystemExit(1)


def _worker(index: int, steps: int, seed: int, out: str) -> WorkerResult:
    from hulc2_app.record.session import EnvRecording
    from hulc2_app.sim.env import PlayTableEnv
    from hulc2_app.tasks.play import scripted_play

    started = time.perf_counter()
    env = PlayTableEnv(SimConfig())
    session = EnvRecording(env, out, source="scripted", seed=seed)
    pending = 0

    def on_step(action, obs, info):
        nonlocal pending
        session.step(action, obs, info)
        pending += 1
        if pending == 15:
            _progress.put(pending)
            pending = 0

    def on_event(event):
        session.recorder.event("task", task=event.task, start_frame=event.start_step, end_frame=event.end_step,
                               success=event.success)

    try:
        report = scripted_play(env, steps, seed, on_step=on_step, on_event=on_event, on_reset=session.start)
    except Exception as exc:  # noqa: BLE001 - reported to the parent; the file stays recoverable
        return WorkerResult(index, str(session.recorder.path), session.recorder.frames, session.recorder.bytes_written,
                            0, 0, [], time.perf_counter() - started, f"{type(exc).__name__}: {exc}")
    _progress.put(pending)
    frames, size = session.recorder.frames, session.recorder.bytes_written
    path = session.close()
    return WorkerResult(index, str(path), frames, path.stat().st_size if path.exists() else size,
                        report.attempted, report.succeeded, report.blocks_lost, time.perf_counter() - started,
                        per_task=report.per_task())


def collect(minutes: float, workers: int, out: str | Path, seed: int, show_progress: bool = True) -> CollectReport:
    """Record `minutes` of simulated scripted play in total, split over `workers` processes."""
    from tqdm import tqdm

    control_hz = SimConfig().control_hz
    total = int(round(minutes * 60 * control_hz))
    shares = [total // workers + (1 if i < total % workers else 0) for i in range(workers)]
    out = str(Path(out))
    Path(out).mkdir(parents=True, exist_ok=True)
    context = mp.get_context("spawn")  # each worker creates its own GL context from scratch
    started = time.perf_counter()
    progress = context.SimpleQueue()  # put() writes through at once: nothing is in flight when a job is ready
    with context.Pool(workers, initializer=_init_worker, initargs=(os.getpid(), progress)) as pool:
        jobs = [pool.apply_async(_worker, (i, n, seed + i, out)) for i, n in enumerate(shares) if n > 0]
        with tqdm(total=total, unit="frame", desc="collect", disable=not show_progress) as bar:
            while not all(j.ready() for j in jobs) or not progress.empty():
                while not progress.empty():
                    bar.update(progress.get())
                time.sleep(0.1)
        results = [j.get() for j in jobs]
    return CollectReport(results, time.perf_counter() - started)
