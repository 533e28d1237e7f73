"""DataJobs (ModelsController.data): the Train tab's data actions, auto-annotate and extract labels, one at a time
as child processes, and a watch on what the data panel shows.

An action is the command line's own command, `hulc2-app annotate auto --json` or `labels extract --json`, niced,
read through its output as the training job is (train_job.py): its progress lines (annotate/auto.py
progress_lines) on stderr, its result on stdout, and its last other stderr line as the error when it fails.
A thread of the app would hold the GIL for most of the work (the oracle's Python over every window, reading
the states): auto-annotating a 15-minute recording on a busy 2-core machine, a 10 ms timer in the app ran 2 ms
late at the median and up to 0.65 s late with a thread, against 0.16 ms and 0.09 s with a child, which also
finished sooner (30 s against 54 s, its ~4 s start and ~200 MB included). So the sim loop and the browser stay
smooth, and a crash is a failed job with its message.

The watch polls about once a second what the panel is made of: the store's revision (any process's write), the
labels file's modification time and the recordings folder's listing (a recording finished or removed), and tells
its listeners when one of them changed; a job's progress tells them too. Other views add what they show to the
same poll (watch).
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from hulc2_app.annotate.auto import parse_progress
from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.config import DATA, FOLDERS
from hulc2_app.files import file_key
from hulc2_app.record.schemas import FINAL_SUFFIX
from hulc2_app.ui.errors import UserError
from hulc2_app.ui.train_job import NICENESS

POLL_S = 1.0  # how often the watch looks at the data (the panel is at most this late)
PROGRESS_S = 0.25  # within a stage, at most this often a job's progress reaches the listeners (each redraws the tab)
log = logging.getLogger(__name__)


@dataclass
class DataJob:
    """One data action in the background: state is running, done or failed."""

    name: str  # what the user pressed: "Auto-annotate" or "Extract labels"
    state: str = "running"
    progress: float = 0.0  # 0..1
    text: str = "starting"  # what it is doing now
    result: dict | None = None  # the command's result (AutoReport.to_dict(), extract_labels' stats)
    error: UserError | None = None
    done: threading.Event = field(default_factory=threading.Event)

    @property
    def running(self) -> bool:
        return self.state == "running"

    @property
    def skipped(self) -> list[str]:
        """Each recording the command could not read, as "path: why" (the others went on)."""
        return list((self.result or {}).get("skipped", ()))


def data_key(recordings_dir: Path, store: AnnotationStore) -> tuple:
    """What changes whenever the data panel's content may: the store's revision, the labels file's time and
    size, and the finished recordings in the folder with their sizes and times."""
    recordings = tuple((p.name, file_key(p)) for p in sorted(recordings_dir.glob(f"*{FINAL_SUFFIX}")))
    return store.revision(), file_key(FOLDERS.labels_path(recordings_dir)), recordings


class DataJobs:
    """The data actions of one recordings folder (one running at a time) and the watch on its data."""

    def __init__(self, recordings_dir: str | Path, store: AnnotationStore) -> None:
        self.recordings_dir = Path(recordings_dir)
        self.store = store
        self.job: DataJob | None = None
        self._process: subprocess.Popen | None = None
        self.listeners: list[Callable[[DataJob | None], None]] = []  # job: its progress; None: the data changed
        self._watched: list[list] = []  # [key(), on_change(), the key last seen] (watch)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._watch = threading.Thread(target=self._poll, name="data-watch", daemon=True)
        self._watch.start()

    def close(self) -> None:
        """Stop the watch and a running job (SIGTERM: what it has written stays, as an interrupted command's)."""
        self._stop.set()
        if self.job is not None and self.job.running and self._process is not None:
            self._process.terminate()
        self._watch.join(timeout=5)

    def auto_annotate(self, fraction: float = DATA.annotate_fraction, seed: int = 0) -> DataJob:
        """`annotate auto` in the background: top every recording up to fraction x frames windows."""
        return self._start("Auto-annotate", ["annotate", "auto", "--fraction", repr(float(fraction)),
                                             "--seed", str(int(seed))])

    def extract_labels(self, horizon: int = DATA.label_horizon) -> DataJob:
        """`labels extract` in the background: the affordance labels of the annotated frames, saved as the
        folder's labels file."""
        return self._start("Extract labels", ["labels", "extract", "--horizon", str(int(horizon))])

    def _start(self, name: str, command: list[str]) -> DataJob:
        argv = [sys.executable, "-m", "hulc2_app.cli", *command, "--json", "--recordings", str(self.recordings_dir)]
        return self._spawn(name, argv)

    def _spawn(self, name: str, argv: list[str]) -> DataJob:
        with self._lock:
            if self.job is not None and self.job.running:
                raise UserError(f"{self.job.name} is still running ({100 * self.job.progress:.0f}%): "
                                f"wait for it to finish before starting {name}")
            job = self.job = DataJob(name)
            env = dict(os.environ, PYTHONUNBUFFERED="1")
            self._process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                                             start_new_session=True)
        try:
            os.setpriority(os.PRIO_PROCESS, self._process.pid, NICENESS)
        except OSError:
            pass  # not allowed here: it runs at normal priority
        threading.Thread(target=self._follow, args=(job, self._process), name=f"data-job {name}", daemon=True).start()
        return job

    def _follow(self, job: DataJob, process: subprocess.Popen) -> None:
        stdout: list[str] = []
        reader = threading.Thread(target=lambda: stdout.append(process.stdout.read()), daemon=True)
        reader.start()
        said, last = [], 0.0
        for line in process.stderr:
            progress = parse_progress(line)
            if progress is None:
                if line.strip():
                    said.append(line.strip())
                continue
            stage_changed = progress[1] != job.text  # a new stage is always shown, the frames within one now and then
            job.progress, job.text = min(max(progress[0], 0.0), 1.0), progress[1]
            if stage_changed or time.monotonic() - last >= PROGRESS_S:
                last = time.monotonic()
                self._tell(job)
        code = process.wait()
        reader.join()
        try:
            job.result = json.loads("".join(stdout)) if code == 0 else None
        except json.JSONDecodeError:
            job.result = None
        if code == 0 and job.result is not None:
            job.progress, job.state = 1.0, "done"
        else:
            job.state = "failed"
            message = said[-1] if said else f"it exited with code {code}"
            prefix = "hulc2-app "  # the command line's own "hulc2-app annotate: ..." prefix
            if message.startswith(prefix) and ": " in message:
                message = message.split(": ", 1)[1]
            job.error = UserError(f"{job.name} failed: {message}")
        job.done.set()
        self._tell(job)

    def _tell(self, job: DataJob | None) -> None:
        for listener in list(self.listeners):
            try:
                listener(job)
            except Exception:  # one broken view must not stop the job or the watch
                log.exception("a data listener failed")

    def watch(self, key: Callable[[], object], on_change: Callable[[], None]) -> None:
        """Also call on_change whenever key() changes, on the same poll (the Train tab's runs: models/ file times)."""
        self._watched.append([key, on_change, key()])

    def _poll(self) -> None:
        seen = None
        while not self._stop.wait(POLL_S if seen is not None else 0.0):
            try:
                key = data_key(self.recordings_dir, self.store)
                if key != seen:
                    seen = key
                    self._tell(None)
                for entry in list(self._watched):
                    now = entry[0]()
                    if now != entry[2]:
                        entry[2] = now
                        entry[1]()
            except OSError:
                continue  # a folder is being moved or removed: look again next time
            except Exception:  # a broken view must not end the watch
                log.exception("a data watch failed")
