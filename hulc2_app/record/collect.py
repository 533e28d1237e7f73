"""`hulc2-app collect`: scripted play recorded to MCAP by parallel worker processes.

Each worker owns one environment and writes one file; the parent only shows progress and watches the workers.
Workers end with the parent, however it ends (on Linux: the parent-death signal, SIGTERM), and nothing else
outlives it: progress goes through a pipe each worker inherits, not a Manager's server process. A worker that
dies (a crash, a kill) leaves its file with the in-progress suffix, every second of it fsync'ed, which recovery
(`hulc2-app recover`, or the app at start-up) turns into a valid recording; the other workers play to their end
and collect then fails with a message naming the dead one. Ctrl+C reaches the workers too (a terminal signals the
whole process group): they ignore it and the parent stops them, so it reads as one line, not a traceback each.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import os
import shlex
import signal
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from multiprocessing.context import BaseContext
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import TYPE_CHECKING

from hulc2_app.config import SimConfig
from hulc2_app.errors import Hulc2Error

if TYPE_CHECKING:
    from tqdm import tqdm

MAX_WORKERS = 64  # one process, one simulator and one file each; more is a typo, not a machine
PROGRESS_FRAMES = 15  # a worker reports its frames this many at a time (a second of play)
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


class CollectError(Hulc2Error):
    """A worker ended without finishing its file; the message names it, how it ended and how to keep its file."""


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


def _init_worker(parent: int) -> None:
    """First thing in a worker: ignore Ctrl+C and die with the parent.

    SIGINT is ignored because the parent stops the workers itself; it was blocked while the parent started this
    process (_sigint_blocked), so one sent meanwhile is dropped here, not raised half-way through start-up.
    SIGTERM keeps its default action, so a worker whose parent died stops at once and leaves its `.mcap.part` as
    a crash would (complete chunks up to the last second; recovery keeps them).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    if sys.platform.startswith("linux"):
        # Sent when the thread that started this process ends: the one that called collect(), which waits for
        # every worker before it returns, so only the parent's own end sends it.
        if ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if os.getppid() != parent:  # the parent died before the signal was armed: nobody would send it
        raise SystemExit(1)


def _work(index: int, steps: int, seed: int, out: str, parent: int, pipe: Connection) -> None:
    """A worker process: its file's path, then its frames as they are recorded, then its result, over its pipe."""
    _init_worker(parent)
    pipe.send(_worker(index, steps, seed, out, pipe))


def _worker(index: int, steps: int, seed: int, out: str, pipe: Connection) -> WorkerResult:
    from hulc2_app.record.session import EnvRecording
    from hulc2_app.sim.env import PlayTableEnv
    from hulc2_app.tasks.play import scripted_play

    started = time.perf_counter()
    env = PlayTableEnv(SimConfig())
    session = EnvRecording(env, out, source="scripted", seed=seed)
    pipe.send(str(session.recorder.path))  # the file to recover should this worker die
    pending = 0

    def on_step(action, obs, info):
        nonlocal pending
        session.step(action, obs, info)
        pending += 1
        if pending == PROGRESS_FRAMES:
            pipe.send(pending)
            pending = 0

    def on_event(event):
        session.recorder.event("task", task=event.task, start_frame=event.start_step, end_frame=event.end_step,
                               success=event.success)

    try:
        report = scripted_play(env, steps, seed, on_step=on_step, on_event=on_event, on_reset=session.start)
    except Exception as exc:  # noqa: BLE001 - reported to the parent; the file stays recoverable
        return WorkerResult(index, str(session.recorder.path), session.recorder.frames, session.recorder.bytes_written,
                            0, 0, [], time.perf_counter() - started, f"{type(exc).__name__}: {exc}")
    pipe.send(pending)
    frames, size = session.recorder.frames, session.recorder.bytes_written
    path = session.close()
    return WorkerResult(index, str(path), frames, path.stat().st_size if path.exists() else size,
                        report.attempted, report.succeeded, report.blocks_lost, time.perf_counter() - started,
                        per_task=report.per_task())


@dataclass
class _Running:
    """The parent's view of one worker process."""

    index: int
    process: BaseProcess
    pipe: Connection  # the reading end; the worker holds the only writing end
    steps: int
    path: str | None = None  # its file, with the in-progress suffix until the worker finishes it
    frames: int = 0
    result: WorkerResult | None = None

    def ended(self) -> str:
        """How the process ended (once it has), for a person: "was killed by SIGSEGV", "exited with status 1"."""
        code = self.process.exitcode
        if code >= 0:
            return f"exited with status {code}" + (" (its error is above)" if code else " without its result")
        try:
            name = signal.Signals(-code).name
        except ValueError:  # a real-time signal has no name
            name = f"signal {-code}"
        return f"was killed by {name}"

    def death(self) -> str:
        """What became of a worker that did not finish, and how to keep what it recorded."""
        where = (f"its unfinished file {self.path} is recoverable: hulc2-app recover {shlex.quote(self.path)}"
                 if self.path else "before it began recording")
        return f"worker {self.index} (pid {self.process.pid}) {self.ended()} after {self.frames} of {self.steps} frames; {where}"


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT held back while workers start: they inherit the blocked mask through exec and ignore the signal
    before they unblock it, so a Ctrl+C meanwhile reaches only the parent, once this ends."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _start(context: BaseContext, index: int, steps: int, seed: int, out: str) -> _Running:
    """One worker process started, with the reading end of its pipe."""
    reader, writer = context.Pipe(duplex=False)
    process = context.Process(target=_work, args=(index, steps, seed, out, os.getpid(), writer),
                              name=f"collect-worker-{index}")
    process.start()
    writer.close()  # the worker's end of the pipe closes when it exits, however it ends: that is how it is seen to end
    return _Running(index, process, reader, steps)


def _watch(workers: list[_Running], bar: tqdm) -> None:
    """Read every worker's pipe until each has ended, the frames onto the bar; a worker that dies is named on
    the bar at once, and the others go on.

    A pipe each, not one shared queue: a worker killed while it writes would hold a shared queue's lock forever
    (every other worker would block on its next put) or leave half a message in it."""
    reading = {w.pipe: w for w in workers}
    while reading:
        for pipe in wait(list(reading)):
            worker = reading[pipe]
            try:
                message = pipe.recv()
            except (EOFError, OSError):  # the process is gone (after its result, or killed, even half-way through a message)
                del reading[pipe]
                worker.process.join()
                if worker.result is None:
                    bar.set_postfix_str(f"worker {worker.index} {worker.ended()}")
                continue
            if isinstance(message, WorkerResult):
                worker.result = message
            elif isinstance(message, str):
                worker.path = message
            else:
                worker.frames += message
                bar.update(message)


def _stop(workers: list[_Running]) -> None:
    """End the workers still running (Ctrl+C, an error in the parent) and reap every one: none outlives collect.
    SIGTERM's default action ends a worker at once; its file stays recoverable."""
    for worker in workers:
        if worker.process.is_alive():
            worker.process.terminate()
    for worker in workers:
        worker.process.join()
        worker.pipe.close()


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
    running: list[_Running] = []
    try:
        with _sigint_blocked():
            running += [_start(context, i, n, seed + i, out) for i, n in enumerate(shares) if n > 0]
        with tqdm(total=total, unit="frame", desc="collect", disable=not show_progress) as bar:
            _watch(running, bar)
    except KeyboardInterrupt:  # the workers are stopped below; say where what they recorded is
        raise KeyboardInterrupt(f"the unfinished files in {out} are kept; hulc2-app recover {shlex.quote(out)} turns "
                                "them into recordings") from None
    finally:
        _stop(running)
    dead = [w for w in running if w.result is None]
    if dead:
        finished = [w.result.path for w in running if w.result is not None and w.result.path]
        raise CollectError("; ".join(w.death() for w in dead)
                           + (f"; the other workers' files are complete: {', '.join(finished)}" if finished else ""))
    return CollectReport([w.result for w in running], time.perf_counter() - started)
