"""The viser app: server, 3D scene, tabs. `hulc2-app serve` runs it."""

from __future__ import annotations

import errno
import socket
import threading
from dataclasses import dataclass
from pathlib import Path

from hulc2_app.config import FOLDERS
from hulc2_app.ui.access import AccessPolicy, new_token, start_viser_server, url_host
from hulc2_app.ui.affordance_tab import AffordanceTab
from hulc2_app.ui.agent_tab import AgentTab
from hulc2_app.ui.controller import AppController
from hulc2_app.ui.recordings_tab import RecordingsTab
from hulc2_app.ui.scene_view import SceneView, as_tuple
from hulc2_app.ui.teleop_tab import TeleopTab
from hulc2_app.ui.train_tab import TrainTab


@dataclass(frozen=True)
class ServeConfig:
    host: str = "127.0.0.1"
    port: int = 8080
    recordings: str = FOLDERS.recordings
    models: str = FOLDERS.models
    view_meshes: str = "full"  # "low" for browsers without a GPU
    token: str | None = None  # None: a new one for this launch
    allow_remote: bool = False  # accept any Host header (token and Origin still checked)


class ListenError(OSError):
    """The server cannot listen on the address and port asked for (in use, not this machine's, ...)."""


def check_listen(host: str, port: int) -> int:
    """The port (a free one for 0) after binding every address `host` stands for and letting go.

    viser would move to the next port when one is taken (and wait forever when none works), so
    a port or address that cannot be had is a ListenError here, before anything is built.
    """
    where = f"{url_host(host)}:{port}"
    try:
        infos = set(socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE))
    except socket.gaierror as exc:
        raise ListenError(errno.EADDRNOTAVAIL, f"cannot listen on {where}: {exc.strerror}") from exc
    sockets: list[socket.socket] = []
    try:
        # As asyncio binds them: SO_REUSEADDR, IPv6 sockets for IPv6 only.
        for family, kind, proto, _, address in infos:
            sock = socket.socket(family, kind, proto)
            sockets.append(sock)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if family == socket.AF_INET6:
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            sock.bind((address[0], port, *address[2:]))
            port = sock.getsockname()[1]  # with port 0 every address takes the first one's port
    except OSError as exc:
        raise ListenError(exc.errno, f"cannot listen on {where}: {exc.strerror}") from exc
    finally:
        for sock in sockets:
            sock.close()
    return port


class App:
    """A running app: the controller plus the viser server that shows it."""

    def __init__(self, config: ServeConfig = ServeConfig()) -> None:
        self.config = config
        port = check_listen(config.host, config.port)
        self.policy = AccessPolicy(new_token() if config.token is None else config.token, port, config.host, config.allow_remote)
        self.controller = AppController(Path(config.recordings), models=Path(config.models))
        try:
            self.server = start_viser_server(self.policy, label="hulc2-app", verbose=False)
            if self.server.get_port() != port:  # taken since check_listen: viser moved on
                self.server.stop()
                raise ListenError(errno.EADDRINUSE, f"cannot listen on {url_host(config.host)}:{port}: "
                                                    "the port was taken while the app started")
        except BaseException:
            self.controller.close()
            raise
        self.server.gui.configure_theme(control_width="large", dark_mode=False)
        self.view = SceneView(self.server, self.controller.env, self.config.view_meshes)
        tabs = self.server.gui.add_tab_group()
        with tabs.add_tab("Teleop"):
            self.teleop = TeleopTab(self.server, self.controller.teleop)
        with tabs.add_tab("Recordings"):
            self.recordings = RecordingsTab(self.server, self.controller.recordings, self.view)
        with tabs.add_tab("Train"):
            self.train = TrainTab(self.server, self.controller.models)
        with tabs.add_tab("Affordance"):
            self.affordance = AffordanceTab(self.server, self.controller, self.recordings.current_frame)
        with tabs.add_tab("Agent"):
            self.agent = AgentTab(self.server, self.controller.agent)
        self.teleop.on_recording_saved = lambda path: self.recordings.select_newest()
        # Grabbing the gizmo is about the live robot: the 3D view leaves a recording under review.
        self.teleop.gizmo.on_update(lambda event: self.recordings.show_live() if event.client is not None else None)
        self.controller.agent.run_listeners.append(self._gizmo_to_goal)
        self.controller.teleop.loop.add_listener(lambda env, obs, info: self.view.update(env))
        self.server.on_client_connect(SceneView.default_camera)
        self.controller.start()

    @property
    def url(self) -> str:
        """The page to open on this machine, with the token (0.0.0.0 and :: as their loopback)."""
        host = url_host(self.config.host)
        host = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}.get(host, host)
        return f"http://{host}:{self.policy.port}/?token={self.policy.token}"

    def _gizmo_to_goal(self, taken_over: bool) -> None:
        """After an agent's run teleop holds the arm where it is: the gizmo goes there, so that grabbing it
        next moves the arm from there (unless the user has it in hand: a gizmo move ended the run)."""
        if not taken_over:
            pos, wxyz = self.controller.teleop.goal_pose()
            self.teleop.gizmo.position, self.teleop.gizmo.wxyz = as_tuple(pos), as_tuple(wxyz)

    def close(self) -> None:
        self.recordings.close()
        self.affordance.close()
        self.agent.close()
        self.controller.close()
        self.server.stop()

    def wait(self) -> None:
        threading.Event().wait()
