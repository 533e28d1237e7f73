"""Teleop responsiveness with a connected browser: goal change -> moved robot pose streamed, and the
simulation rate while recording both cameras and streaming previews.

Run: python benchmarks/bench_teleop.py  (needs /usr/bin/chromium; all figures from this one run)
"""

from __future__ import annotations

import os
import socket
import tempfile
import threading
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from playwright.sync_api import sync_playwright  # noqa: E402

from hulc2_app.ui.app import App, ServeConfig  # noqa: E402

FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    with tempfile.TemporaryDirectory() as folder, sync_playwright() as p:
        app = App(ServeConfig(port=_port(), recordings=folder, view_meshes="low"))
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=FLAGS)
        page = browser.new_page(viewport={"width": 960, "height": 600})
        page.goto(app.url)
        page.get_by_role("button", name="Close gripper").wait_for(timeout=60000)
        time.sleep(2.0)

        streamed = threading.Event()
        state = {"tcp": None, "from": None, "moved_at": None}

        def after_stream(env, obs, info):  # runs in the sim thread after the scene update was queued
            tcp = env.tcp_pose()[0]
            state["tcp"] = tcp
            if state["from"] is not None and state["moved_at"] is None:
                if np.linalg.norm(tcp - state["from"]) > 0.002:
                    state["moved_at"] = time.perf_counter()
                    streamed.set()

        app.controller.teleop.loop.add_listener(after_stream)
        latencies = []
        rng = np.random.default_rng(0)
        for _ in range(40):
            # Wait for the arm to settle, then change the goal at a random moment of the control
            # period, as a gizmo drag does (no call into the sim thread first: that would sync to it).
            time.sleep(0.6 + rng.uniform(0.0, 1 / 15))
            goal, wxyz = app.controller.teleop.goal_pose()
            step = rng.uniform(-0.04, 0.04, 3)
            state["moved_at"] = None
            streamed.clear()
            state["from"] = state["tcp"].copy()
            start = time.perf_counter()
            app.controller.teleop.set_target(goal + step, wxyz)  # what the gizmo callback does
            streamed.wait(2.0)
            if state["moved_at"] is not None:
                latencies.append((state["moved_at"] - start) * 1e3)
            state["from"] = None

        app.controller.teleop.start_recording()
        steps0, t0 = app.controller.teleop.loop.steps, time.perf_counter()
        time.sleep(20.0)
        rate = (app.controller.teleop.loop.steps - steps0) / (time.perf_counter() - t0)
        frames = app.controller.teleop.recording_status()["frames"]
        app.controller.teleop.stop_recording()
        browser.close()
        app.close()
    print(f"goal change -> moved robot pose streamed: median {np.median(latencies):.0f} ms, "
          f"p90 {np.percentile(latencies, 90):.0f} ms ({len(latencies)} moves, browser connected)")
    print(f"simulation rate while recording both cameras and streaming previews: {rate:.2f} Hz "
          f"({100 * (rate / 15 - 1):+.1f}% of 15 Hz), {frames} frames recorded")


if __name__ == "__main__":
    main()
