"""The viser app: server, 3D scene, tabs. `hulc2-app serve` runs it."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import viser

from hulc2_app.ui.affordance_tab import AffordanceTab
from hulc2_app.ui.controller import AppController
from hulc2_app.ui.recordings_tab import RecordingsTab
from hulc2_app.ui.scene_view import SceneView
from hulc2_app.ui.teleop_tab import TeleopTab
from hulc2_app.ui.train_tab import TrainTab


@dataclass(frozen=True)
class ServeConfig:
    host: str = "127.0.0.1"
    port: int = 8080
    recordings: str = "recordings"
    models: str = "models"
    view_meshes: str = "full"  # "low" for browsers without a GPU


class App:
    """A running app: the controller plus the viser server that shows it."""

    def __init__(self, config: ServeConfig = ServeConfig()) -> None:
        self.config = config
        self.controller = AppController(Path(config.recordings), models=Path(config.models))
        self.server = viser.ViserServer(host=config.host, port=config.port, label="hulc2-app", verbose=False)
        self.server.gui.configure_theme(control_width="large", dark_mode=False)
        self.view = SceneView(self.server, self.controller.env, self.config.view_meshes)
        tabs = self.server.gui.add_tab_group()
        with tabs.add_tab("Teleop"):
            self.teleop = TeleopTab(self.server, self.controller)
        with tabs.add_tab("Recordings"):
            self.recordings = RecordingsTab(self.server, self.controller)
        with tabs.add_tab("Train"):
            self.train = TrainTab(self.server, self.controller)
        with tabs.add_tab("Affordance"):
            self.affordance = AffordanceTab(self.server, self.controller, self.recordings.current_frame)
        self.teleop.on_recording_saved = lambda path: self.recordings.select_newest()
        self.controller.loop.add_listener(lambda env, obs, info: self.view.update(env))
        self.server.on_client_connect(SceneView.default_camera)
        self.controller.start()

    @property
    def url(self) -> str:
        return f"http://{self.config.host}:{self.server.get_port()}"

    def close(self) -> None:
        self.affordance.close()
        self.controller.close()
        self.server.stop()

    def wait(self) -> None:
        threading.Event().wait()
