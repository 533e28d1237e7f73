"""The simulation's rate while the HULC++ agent acts in the app with previews on: the Teleop tab's camera
previews and the Agent tab's heatmap and status refreshes, with a headless Chromium showing the Agent tab
(--no-browser: the app alone). The agent's subtasks run one after another (a chain per seed, from seed 0)
until --seconds of acting have passed; the rate is measured between consecutive sim steps while it acts.

Run: python benchmarks/agent_tab_rate.py [--models models] [--seconds 40] [--no-browser]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from hulc2_app.ui.app import App, ServeConfig  # noqa: E402

FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def _browser_on(url: str, enabled: bool):
    """A headless Chromium page on the Agent tab (nothing when not enabled)."""
    if not enabled:
        yield None
        return
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=FLAGS)
        page = browser.new_page(viewport={"width": 960, "height": 1000})
        page.goto(url)
        page.get_by_role("tab", name="Agent").wait_for(timeout=60000)
        page.get_by_role("tab", name="Agent").click()
        yield page
        browser.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", default="models", help="the models folder (its active affordance model and policy)")
    parser.add_argument("--seconds", type=float, default=40.0, help="seconds of the agent acting to measure")
    parser.add_argument("--no-browser", action="store_true", help="no browser connected")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        app = App(ServeConfig(port=_port(), recordings=folder, models=args.models, view_meshes="low"))
        agent = app.controller.agent
        try:
            with _browser_on(app.url, not args.no_browser):
                ticks: list[float] = []
                app.controller.teleop.loop.add_listener(
                    lambda env, obs, info: ticks.append(time.perf_counter()) if agent.running else None)
                acting, runs, seed = 0.0, [], 0
                while acting < args.seconds:
                    start = len(ticks)
                    agent.run_chain(seed)  # loads the agent the first time
                    while agent.running:
                        time.sleep(0.1)
                    gaps = np.diff(ticks[start:])
                    acting += float(gaps.sum())
                    status = agent.status()
                    runs.append((seed, status["completed"], sum(r["steps"] + r["approach_steps"] for r in status["chain"])))
                    seed += 1
                    ticks.append(float("nan"))  # no gap across runs
                gaps = np.diff(np.array(ticks))
                gaps = gaps[np.isfinite(gaps)]
        finally:
            app.close()
    hz = 1.0 / gaps
    print(f"agent {agent.kind} with {agent.status()['models']}, browser {'no' if args.no_browser else 'yes'}: "
          f"{len(gaps) + 1} steps over {gaps.sum():.1f} s in {len(runs)} chains "
          f"(seed, subtasks done, steps: {runs})")
    print(f"sim rate while acting: median {np.median(hz):.2f} Hz, overall {len(gaps) / gaps.sum():.2f} Hz, "
          f"5th percentile {np.percentile(hz, 5):.2f} Hz, slowest step {1e3 * gaps.max():.0f} ms")


if __name__ == "__main__":
    main()
