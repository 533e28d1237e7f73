"""ModelsController: the app's side of models/ — the training job, each model kind's runs and active run,
and the affordance model the active one loads (what the Train and Affordance tabs call).

"Follow the live camera" predicts twice a second and checking a run reads its weights, so the runs and
the active ones are looked up from modification times and only re-read when one of them changes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hulc2_app.affordance.predict import AffordancePredictor, Prediction
from hulc2_app.affordance.runs import read_config
from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.model_kinds import MODEL_KINDS
from hulc2_app.sim.cameras import CameraCalibration
from hulc2_app.training.checkpoint import CheckpointError
from hulc2_app.training.run_folder import ACTIVE_FILE, FILES, Run, RunKind, read_json
from hulc2_app.ui.data_jobs import DataJobs
from hulc2_app.ui.errors import UserError
from hulc2_app.ui.train_job import TrainingJob, TrainOptions


def _run_kind(kind: str) -> RunKind:
    if kind not in MODEL_KINDS:
        raise UserError(f"no model kind {kind!r}; there are: {', '.join(MODEL_KINDS)}")
    return MODEL_KINDS[kind].runs


class ModelsController:
    """One training job at a time and the affordance predictor of the active run."""

    def __init__(self, models_dir: str | Path, recordings_dir: str | Path, store: AnnotationStore) -> None:
        self.models_dir = Path(models_dir)
        self.recordings_dir = Path(recordings_dir)
        self.store = store
        self.data = DataJobs(self.recordings_dir, store)  # auto-annotate, extract labels, the data watch
        self.job: TrainingJob | None = None
        self.job_listeners: list[Callable[[TrainingJob], None]] = []  # called from the job's threads
        self._predictor: AffordancePredictor | None = None
        self._predictor_key: tuple | None = None
        self._encoder = None
        # (file times, {kind: (its runs, its active run)}), each kind listed when first asked for
        self._listed: tuple[tuple, dict[str, tuple[list[Run], Run | None]]] | None = None
        self._lock = threading.Lock()

    def close(self) -> None:
        self.data.close()
        if self.job is not None:
            self.job.cancel()

    # ---------------------------------------------------------------- training
    def start_training(self, name: str = "", kind: str = "affordance", **settings) -> TrainingJob:
        """Launch `train <kind>` on this app's recordings as a child process (one job at a time); settings
        by field name (the Train tab's form), checked by the kind's config (ConfigError, a Hulc2Error)."""
        if self.job is not None and self.job.running:
            raise UserError(f"training {self.job.name} is still running; cancel it or wait")
        name = "-".join(str(name or "").split()) or f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}"
        if "/" in name or name.startswith(".") or (self.models_dir / name).exists():
            raise UserError(f"pick another run name: {name!r} exists or is not a plain folder name")
        options = TrainOptions(str(self.recordings_dir), str(self.models_dir / name), kind, settings)
        if not self.store.windows():
            raise UserError("no annotated windows yet: press Auto-annotate under Data (or annotate recordings in the "
                            "Recordings tab) first")
        self.models_dir.mkdir(parents=True, exist_ok=True)
        self.job = TrainingJob(options, on_change=self._on_job_change)
        return self.job

    def cancel_training(self) -> None:
        if self.job is None or not self.job.running:
            raise UserError("no training is running")
        self.job.cancel()

    def _on_job_change(self, job: TrainingJob) -> None:
        for listener in list(self.job_listeners):
            listener(job)

    # ---------------------------------------------------------------- runs
    def runs(self, kind: str = "affordance") -> list[Run]:
        """Every run of a model kind in models/, newest first (RunKind.runs), re-read only when models/ changed."""
        return self._listing(kind)[0]

    def active_run(self, kind: str = "affordance") -> Run | None:
        """The run of a kind the app uses (RunKind.active: predictions use the affordance one, the agent the
        policy), re-read only when models/ changed."""
        return self._listing(kind)[1]

    def active_reason(self, kind: str = "affordance") -> str | None:
        """Why the kind's active run is the one (RunKind.active's rule): "chosen" when models/active.json names
        it, else "best kept evaluation" (saying why a choice was passed over), None without an active run."""
        active = self.active_run(kind)
        if active is None:
            return None
        chosen = (read_json(self.models_dir / ACTIVE_FILE) or {}).get(kind)
        if chosen == active.name:
            return "chosen"
        usable = [r for r in self.runs(kind) if r.usable]
        why = ("the only usable run" if len(usable) == 1 else "best kept evaluation" if active.best else
               "newest run, none evaluated yet")
        if chosen:
            problem = next((r.problem for r in self.runs(kind) if r.name == chosen), "it is gone")
            why += f"; the chosen {chosen} cannot be used: {problem}"
        return why

    def _listing(self, kind: str) -> tuple[list[Run], Run | None]:
        runs_of = _run_kind(kind)
        key = self.folder_times()
        listed = self._listed
        if listed is None or listed[0] != key:
            listed = self._listed = (key, {})
        if kind not in listed[1]:
            runs = runs_of.runs(self.models_dir)
            listed[1][kind] = (runs, runs_of.active(self.models_dir, runs))
        return listed[1][kind]

    def folder_times(self) -> tuple:
        """Modification times of models/, active.json and each run folder and its files: a run appearing,
        finishing an evaluation or being chosen changes one of them."""
        if not self.models_dir.is_dir():
            return ()
        paths = [self.models_dir, self.models_dir / ACTIVE_FILE]
        for folder in sorted(p for p in self.models_dir.iterdir() if p.is_dir()):
            paths += [folder, *(folder / name for name in FILES)]
        return tuple((str(p), p.stat().st_mtime_ns) for p in paths if p.exists())

    def set_active_run(self, name: str, kind: str = "affordance") -> Run:
        """Make a run the one the app uses for its kind (the other kinds' choices stay)."""
        try:
            return _run_kind(kind).set_active(self.models_dir, name)
        except CheckpointError as exc:
            raise UserError(str(exc)) from None

    # ---------------------------------------------------------------- affordances
    def predict(self, rgb: np.ndarray, text: str, calibration: CameraCalibration) -> tuple[Prediction, Run]:
        """The active run's prediction for an instruction on a static-camera image."""
        with self._lock:
            predictor, run = self._affordance_predictor()
            try:
                return predictor.predict(rgb, text, calibration), run
            except ValueError as exc:
                raise UserError(str(exc)) from None

    def _affordance_predictor(self) -> tuple[AffordancePredictor, Run]:
        """The active run's model, reloaded when the active run or its weights change."""
        run = self.active_run()
        if run is None:
            broken = [r.problem for r in self.runs() if r.problem is not None]
            raise UserError(f"no usable affordance model in {self.models_dir}: {broken[0]}" if broken else
                            "no trained affordance model yet: train one in the Train tab "
                            "(or `hulc2-app train affordance`)")
        try:
            key = (str(run.path), (run.path / "model.pt").stat().st_mtime_ns)
        except OSError:
            raise UserError(f"the run {run.name} was removed or cannot be read; pick another in the Train tab") from None
        if key != self._predictor_key:
            try:
                predictor = AffordancePredictor(run.path, encoder=self._shared_encoder(run))
            except CheckpointError as exc:
                raise UserError(str(exc)) from None
            self._predictor, self._predictor_key = predictor, key
        return self._predictor, run

    def _shared_encoder(self, run: Run):
        """One sentence encoder for every checkpoint that uses the same language model."""
        from hulc2_app.language import LanguageModelError, SentenceEncoder

        name = read_config(run.path)["language_model"]
        if self._encoder is None or self._encoder.name != name:
            try:
                self._encoder = SentenceEncoder(name)
            except LanguageModelError as exc:
                raise UserError(str(exc)) from None
        return self._encoder
