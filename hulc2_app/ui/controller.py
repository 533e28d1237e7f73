"""AppController: the app's server side, one controller per concern (what the tabs and tests call).

`teleop` drives the live robot and records it, `recordings` browses and annotates the recordings
folder, `models` trains and loads the affordance model, `agent` lets an agent act in the live sim
instead of teleop; each tab calls only its own. What needs two of them (a prediction on the live
camera or on the frame shown in the Recordings tab) lives here.
Errors are `Hulc2Error`s with messages meant for the user; the tabs show them as notifications.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulc2_app.affordance.predict import Prediction
from hulc2_app.affordance.runs import Run
from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.config import FOLDERS, SimConfig
from hulc2_app.record.recovery import RecoveryResult, recover_all
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.ui.agent import AgentController
from hulc2_app.ui.errors import UserError
from hulc2_app.ui.models import ModelsController
from hulc2_app.ui.recordings import FrameLabel, RecordingRow, RecordingsController
from hulc2_app.ui.teleop import TeleopController

__all__ = ["AffordanceView", "AppController", "FrameLabel", "RecordingRow", "UserError"]


@dataclass(frozen=True)
class AffordanceView:
    """One prediction for the Affordance tab, with the frame it was made on and that frame's label."""

    prediction: Prediction
    rgb: np.ndarray
    run: Run
    text: str
    frame: int | None  # None: the live camera
    label: FrameLabel | None

    @property
    def label_error_px(self) -> float | None:
        if self.label is None:
            return None
        return float(np.linalg.norm(self.prediction.pixel - self.label.static_uv))


class AppController:
    """The environment, the annotation store and the four controllers built on them."""

    def __init__(self, recordings: str | Path = FOLDERS.recordings, config: SimConfig = SimConfig(),
                 models: str | Path = FOLDERS.models) -> None:
        self.recordings_dir = Path(recordings)
        self.recordings_dir.mkdir(parents=True, exist_ok=True)
        self.recovered: list[RecoveryResult] = recover_all(self.recordings_dir)
        self.store = AnnotationStore(FOLDERS.database_path(self.recordings_dir))
        self.env = PlayTableEnv(config)
        self.recordings = RecordingsController(self.recordings_dir, self.store)
        self.teleop = TeleopController(self.env, self.recordings_dir, on_saved=self.recordings.register)
        self.models = ModelsController(models, self.recordings_dir, self.store)
        self.agent = AgentController(self.teleop, self.models, self.recordings_dir, on_saved=self.recordings.register)
        self._live_calibration = None

    def start(self) -> None:
        self.teleop.start()

    def close(self) -> None:
        self.models.close()
        self.agent.close()
        self.teleop.close()
        self.recordings.close()
        self.env.close()

    def predict_affordance(self, text: str, frame: int | None = None) -> AffordanceView:
        """The active model on the live static camera (frame None) or a frame of the open recording."""
        return self.predict_affordances([text], frame)[0]

    def predict_affordances(self, texts: Sequence[str], frame: int | None = None) -> list[AffordanceView]:
        """Each instruction on one and the same frame (the live camera read once), to compare them."""
        from hulc2_app.annotate.labels import static_calibration

        if frame is None:
            loop = self.teleop.loop
            rgb = loop.obs["rgb_static"]
            if self._live_calibration is None:  # the static camera never moves
                self._live_calibration = loop.call(lambda env: env.camera_calibrations()["static"])
            calibration, label = self._live_calibration, None
        else:
            rgb = self.recordings.frame(frame)["rgb_static"]
            calibration = static_calibration(self.recordings.opened)
            label = self.recordings.frame_labels().get(int(frame))
        views = []
        for text in texts:
            prediction, run = self.models.predict(rgb, text, calibration)
            views.append(AffordanceView(prediction, rgb, run, " ".join(text.split()), frame, label))
        return views
