import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from helpers.llm import LoopbackLLM  # noqa: E402

from hulc2_app.annotate.store import AnnotationStore  # noqa: E402
from hulc2_app.config import SimConfig  # noqa: E402
from hulc2_app.record.reader import Recording  # noqa: E402
from hulc2_app.record.session import EnvRecording  # noqa: E402
from hulc2_app.sim.env import PlayTableEnv  # noqa: E402
from hulc2_app.tasks.catalog import get_task  # noqa: E402
from hulc2_app.tasks.expert import run_task  # noqa: E402
from hulc2_app.tasks.start_states import sample_start  # noqa: E402

# Debian's chromium, driven by Playwright (never `playwright install`); WebGL in software.
CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]


@pytest.fixture(scope="module")
def browser():
    """Headless Chromium for one test module's pages."""
    if not Path(CHROMIUM).exists():
        pytest.fail("the browser test needs Debian's chromium (apt-get install chromium; ./dev test installs it)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        yield browser
        browser.close()


@pytest.fixture(scope="session")
def physics_env() -> PlayTableEnv:
    """An environment without cameras, for fast task-level tests (reset it before use)."""
    return PlayTableEnv(SimConfig(render=False))


@pytest.fixture(scope="session")
def render_env() -> PlayTableEnv:
    """An environment that renders both cameras."""
    env = PlayTableEnv(SimConfig())
    yield env
    env.close()


@pytest.fixture(scope="session")
def recorded(render_env, tmp_path_factory):
    """A recording of lifting the red block, then pressing the red button; each task's window annotated."""
    folder = tmp_path_factory.mktemp("labels")
    env = render_env
    lift, press = get_task("lift_red_block_table"), get_task("turn_on_red_light")
    scene = sample_start(lift, np.random.default_rng(3))
    scene.lights["red"] = False
    session = EnvRecording(env, folder, source="scripted")
    session.start(env.reset(scene=scene))
    block_start = env.block_pose("red")[0]
    spans = []
    for task in (lift, get_task("place_in_container"), press):
        start = session.recorder.frames
        assert run_task(env, task, on_step=session.step, finish=True).success
        spans.append((task, start, session.recorder.frames - 1))
    path = session.close()
    store = AnnotationStore(folder / "annotations.sqlite3")
    with Recording(path) as rec:
        store.register_recording(rec.recording_id, path, len(rec), rec.control_hz)
        for task, start, end in (spans[0], spans[2]):
            store.add(rec.recording_id, start, end, task.train[0], task=task.name, source="auto")
    return folder, store, path, block_start, spans, env


@pytest.fixture
def llm_server():
    """A loopback OpenAI-compatible server (helpers/llm.py), shut down afterwards."""
    s = LoopbackLLM()
    yield s
    s.http.shutdown()
    s.http.server_close()
