"""Agent tab: type an instruction (or run a seeded chain) and watch an agent act in the live sim.

While it acts: the static camera with the heatmap of its affordance prediction and the argmax (cyan), the
predicted point and the approach's target in the 3D view, its phase and steps against the budget, the
oracle's verdict the moment it holds, and a row per subtask of a chain. An abstract instruction ("turn off
all the lights") is planned first: its skill calls in an editable box with the subtask each becomes, then
run in closed loop with a row per attempt (verdict, steps, retries) and the replans with why. Stop, or
moving the gizmo, gives the arm back to teleop. The tab refreshes from a sim listener a few times a second, drawing in its own
thread, so the sim keeps its 15 Hz.
"""

from __future__ import annotations

import logging
import threading

import numpy as np
import viser

from hulc2_app.agent.kinds import AGENT_KINDS
from hulc2_app.errors import Hulc2Error
from hulc2_app.language import clean_instruction
from hulc2_app.planning.closed_loop import LoopConfig
from hulc2_app.planning.factory import BACKENDS
from hulc2_app.planning.plan import Plan
from hulc2_app.tasks.catalog import CATALOG
from hulc2_app.training.settings import form_items
from hulc2_app.ui.agent import AgentController
from hulc2_app.ui.errors import UserError, notify_error
from hulc2_app.ui.images import BLUE, GREEN, GREY, ORANGE, PREDICTION_COLOR, RED, code, dot, heat_overlay, mark
from hulc2_app.ui.plan_run import backend_text, plan_text
from hulc2_app.ui.scene_view import as_tuple
from hulc2_app.ui.train_tab import add_form_field
from hulc2_app.untrusted import markdown_text
from hulc2_app.wording import plural, plus_minus

SUGGEST = "(a catalog wording)"
AUTO = "auto (from the words)"
REFRESH_EVERY = 3  # sim steps between refreshes while an agent acts: 5 Hz at 15 Hz
IDLE_PERIOD_S = 0.5  # the status line's refresh otherwise (loading, a verdict)
TARGET_COLOR = (255, 255, 255)
RESULTS = {"success": f"{dot(GREEN)} success", "budget": f"{dot(RED)} out of steps", "gave_up": f"{dot(RED)} gave up",
           "error": f"{dot(ORANGE)} error", "stopped": f"{dot(GREY)} stopped", "running": f"{dot(BLUE)} running",
           "pending": "·"}


def models_text(status: dict) -> str:
    """The chosen agent and the checkpoints it acts with, by name (run folders' names: as text)."""
    if not status["models"]:
        return f"**{status['kind']}**: the scripted skills (needs no model; the ceiling)"
    parts = [f"{what} {code(name)}" if name else f"{what}: none (train one or choose one in the Train tab)"
             for what, name in status["models"].items()]
    return f"**{status['kind']}** acts with " + " · ".join(parts)


def status_text(status: dict) -> str:
    """The run's live state: instruction, phase, steps against the budget, prediction, verdict, recording (what
    the user typed and the errors, which quote files and models, as text)."""
    lines = []
    if status["loading"]:
        lines.append(f"{dot(GREY)} {markdown_text(status['loading'])}")
    if status["load_error"]:
        lines.append(f"{dot(ORANGE)} {markdown_text(status['load_error'])}")
    if status["instruction"] is None:
        return "\n\n".join(lines or ["Type an instruction and press Run."])
    lines.append(f"**{markdown_text(status['instruction'])}** · judged by the oracle as `{status['judged']['task']}`")
    phase = f"phase **{status['phase']}**" if status["phase"] else "phase -"
    steps = f"step {status['steps']} / {status['budget']}"
    if status["approach_steps"]:
        steps += f" · {plural(status['approach_steps'], 'approach step')} (outside the budget)"
    lines.append(f"{status['run_kind']} · {phase} · {steps}")
    p = status["prediction"]
    if p is not None:
        lines.append(f"prediction: pixel ({p['pixel'][0]:.0f}, {p['pixel'][1]:.0f}) · depth "
                     f"{plus_minus(100 * p['depth'], 100 * p['sigma'], 'cm')} · {p['distance_px']:.0f} px from the TCP")
        if p.get("warning"):
            lines.append(f"**Warning:** {p['warning']}")
    if status["verdict"] is not None:
        lines.append(f"{dot(GREEN if status['verdict']['success'] else RED)} **{markdown_text(status['verdict']['text'])}**")
    if status["chain"] and not status["running"]:
        lines.append(f"chain (seed {status['seed']}): {status['completed']} of {len(status['chain'])} in a row")
    recording = status["recording"]
    if recording["frames"] is not None:
        lines.append(f"{dot(RED)} recording · {plural(recording['frames'], 'frame')}")
    if recording["saved"]:
        lines.append(f"recording saved: {code(recording['saved'].rsplit('/', 1)[-1])} (Recordings tab)")
    if recording["failure"]:
        lines.append(f"{dot(ORANGE)} {markdown_text(recording['failure'])}")
    return "\n\n".join(lines)


def chain_table(rows: list[dict]) -> str:
    """A chain's subtasks as markdown rows: instruction, result, steps."""
    if not rows:
        return ""
    lines = ["| # | instruction | result | steps |", "|---|---|---|---|"]
    for i, row in enumerate(rows, 1):
        steps = f"{row['steps']}" + (f" (+{row['approach_steps']})" if row["approach_steps"] else "")
        lines.append(f"| {i} | {markdown_text(row['instruction'])} | {_result(row['result'])} | {steps} |")
    return "\n".join(lines)


def plan_steps_table(plan: Plan) -> str:
    """The plan box's calls as they would run from the scene now: each call's catalog subtask and wording (the
    planner's text: as text)."""
    if not plan.steps:
        return "nothing to do: " + ("; ".join(map(code, plan.skipped)) + " already" if plan.skipped else "no calls")
    lines = ["| # | call | subtask | instruction |", "|---|---|---|---|"]
    lines += [f"| {i} | {code(s.call)} | {markdown_text(s.task)} | {markdown_text(s.instruction)} |"
              for i, s in enumerate(plan.steps, 1)]
    if plan.skipped:
        lines.append(f"\nskipped (holds already): {', '.join(map(code, plan.skipped))}")
    return "\n".join(lines)


def plan_table(plan: dict | None) -> str:
    """A plan run's attempts as rows (instruction, verdict, steps, a retry's mark), the replans where they came,
    and how it ended (the instruction typed, the planner's lines and reasons, and errors: as text)."""
    if plan is None:
        return ""
    replans = {}
    for replan in plan["replans"]:
        replans.setdefault(replan["after"], []).append(markdown_text(replan["why"]))
    lines = [f"plan for **{markdown_text(plan['instruction'])}** ({'edited' if plan['edited'] else plan['backend']})",
             "", "| # | call | instruction | result | steps |", "|---|---|---|---|---|"]
    for i, row in enumerate(plan["rows"]):
        lines += [f"| ↻ | replanned | {why} | | |" for why in replans.get(i, [])]
        steps = f"{row['steps']}" + (f" (+{row['approach_steps']})" if row["approach_steps"] else "")
        mark = f" (retry {row['retry']})" if row["retry"] else ""
        lines.append(f"| {i + 1} | {code(row['call'])} | {markdown_text(row['instruction'])}{mark} | "
                     f"{_result(row['result'])} | {steps} |")
    lines += [f"| ↻ | replanned | {why} | | |" for why in replans.get(len(plan["rows"]), [])]
    if plan["done"]:
        lines += ["", f"{dot(GREEN)} **done: every subtask succeeded**"]
    elif plan["stopped"]:
        lines += ["", f"{dot(RED)} **{markdown_text(plan['stopped'])}**"]
    return "\n".join(lines)


def _result(result: str) -> str:
    """A subtask's result with its status dot; one this tab does not know, as text."""
    return RESULTS.get(result, markdown_text(result))


def overlay(rgb: np.ndarray, prediction, target) -> np.ndarray:
    """The static image with the prediction's heatmap, its argmax (cyan) and the projected TCP the agent started
    from (white): how far the approach has to go."""
    image = mark(heat_overlay(rgb, prediction.heatmap), target.tcp_pixel, radius=4, color=TARGET_COLOR)
    return mark(image, prediction.pixel, radius=6, color=PREDICTION_COLOR)


class AgentTab:
    def __init__(self, server: viser.ViserServer, controller: AgentController) -> None:
        self.server = server
        self.controller = controller
        self.kind = server.gui.add_dropdown("Agent", options=tuple(AGENT_KINDS), initial_value=controller.kind)
        self.kind.on_update(lambda event: self._set_kind(event.client))
        self.models = server.gui.add_markdown("")
        self.text = server.gui.add_text("Instruction", initial_value="lift the red block from the table")
        self.text.on_update(lambda event: self._judge_later())
        self.suggestions = server.gui.add_dropdown("Suggestions", options=(SUGGEST, *(t.train[0] for t in CATALOG)))
        self.suggestions.on_update(lambda event: self._suggest())
        self.judge_as = server.gui.add_dropdown("Judge as", options=(AUTO, *(t.name for t in CATALOG)))
        self.judge_as.on_update(lambda event: self._judge_later())
        self.judged = server.gui.add_markdown("")
        self.record = server.gui.add_checkbox("Record this run", initial_value=False)
        run = server.gui.add_button("Run", color="green")
        run.on_click(lambda event: self._run(event.client))
        # Stop only while something runs or loads; the refresh below keeps it so
        self.stop_button = server.gui.add_button("Stop", color="red", disabled=True)
        self.stop_button.on_click(lambda event: self.controller.stop())
        # what a run shows, right under its buttons: where the eye is while the agent acts
        self.status = server.gui.add_markdown("")
        self.image = server.gui.add_image(controller.loop.obs["rgb_static"], label="affordance on the static camera")
        self.chain = server.gui.add_markdown("")
        self.plan = server.gui.add_markdown("")
        with server.gui.add_folder("Chain"):
            self.seed = server.gui.add_number("Chain seed", initial_value=0, step=1)
            chain = server.gui.add_button("Run a chain")
            chain.on_click(lambda event: self._run_chain(event.client))
        with server.gui.add_folder("Plan"):
            self.backend = server.gui.add_dropdown("Planner", options=BACKENDS, initial_value="offline")
            self.backend.on_update(lambda event: self._show_backend())
            self.backend_info = server.gui.add_markdown(backend_text("offline"))
            self._planning = threading.Lock()  # held from a "Plan it" press until its plan is shown
            self.plan_button = server.gui.add_button("Plan it")
            self.plan_button.on_click(lambda event: self._plan_pressed(event.client))
            self.plan_box = server.gui.add_text("Skill calls", initial_value="", multiline=True,
                                                hint="one skill call a line; edit, then Run plan")
            self.plan_box.on_update(lambda event: self._later(self._check_plan, None))
            self.plan_steps = server.gui.add_markdown("")
            self.loop_fields = {item: add_form_field(server, item) for item in form_items(LoopConfig)}
            # Run plan only with calls in the box (the check of the box keeps it so)
            self.run_plan_button = server.gui.add_button("Run plan", color="green", disabled=True)
            self.run_plan_button.on_click(lambda event: self._later(self._run_plan, event.client))
        self.marker = server.scene.add_icosphere("/agent/prediction", radius=0.015, color=PREDICTION_COLOR,
                                                 visible=False)
        self.target_marker = server.scene.add_icosphere("/agent/target", radius=0.008, color=TARGET_COLOR,
                                                        visible=False)
        self._shown: dict[str, object] = {}
        self._rgb: np.ndarray | None = None  # the latest static image while an agent acts
        self.frame: np.ndarray | None = None  # the camera frame the image was last drawn on
        self._was_running = False
        self._wake = threading.Event()
        self._closed = threading.Event()
        self._judge_lock = threading.Lock()
        self._judge_later(load=False)  # the models load once the user edits or picks, not at every app start
        controller.loop.add_listener(self._on_step)
        threading.Thread(target=self._refresh_loop, name="agent-tab", daemon=True).start()

    def close(self) -> None:
        self._closed.set()
        self._wake.set()

    # callbacks run in viser's thread pool: they only call the controller
    def _set_kind(self, client) -> None:
        try:
            self.controller.set_kind(self.kind.value)
        except Hulc2Error as exc:
            notify_error(client, exc)
        self._wake.set()

    def _suggest(self) -> None:
        if self.suggestions.value != SUGGEST:
            self.text.value = self.suggestions.value
            self._judge_later()

    def _judge_task(self) -> str | None:
        return None if self.judge_as.value == AUTO else self.judge_as.value

    def _judge_later(self, load: bool = True) -> None:
        """Show which task the oracle will judge by (the first free-text instruction loads a sentence
        encoder: a thread, so typing is not held up); load: the agent starts loading meanwhile."""
        threading.Thread(target=self._judge, args=(self.text.value, self._judge_task(), load), daemon=True).start()

    def _judge(self, text: str, task: str | None, load: bool) -> None:
        with self._judge_lock:
            if (text, task) != (self.text.value, self._judge_task()):
                return  # typed on since
            try:
                judged = self.controller.judge.judge(clean_instruction(text), task)
                self.judged.content = f"judged by the oracle as: **{markdown_text(judged.describe())}**" + (
                    " · more than one task? **Plan it** (below) into subtasks" if judged.how == "nearest" else "")
            except (Hulc2Error, ValueError) as exc:
                self.judged.content = f"cannot judge this instruction: {markdown_text(exc)}"
            if load and not self.controller.running:
                self.controller.prepare()

    def _run(self, client) -> None:
        try:
            self.controller.run(self.text.value, self._judge_task(), record=self.record.value)
        except Hulc2Error as exc:
            notify_error(client, exc)
        self._wake.set()

    def _show_backend(self) -> None:
        try:
            self.backend_info.content = backend_text(self.backend.value)
        except Hulc2Error as exc:
            self.backend_info.content = f"{dot(ORANGE)} {markdown_text(exc)}"

    def _later(self, work, client) -> None:
        """Planning, checking and starting a plan off viser's thread (a language model may take seconds)."""
        threading.Thread(target=work, args=(client,), name="agent-plan-ui", daemon=True).start()

    def _plan_pressed(self, client) -> None:
        """One plan at a time (a language model may take a minute): a press while one is made is refused with a
        note, and the lock is held until that plan is in the box, so an older answer never replaces a newer plan."""
        if not self._planning.acquire(blocking=False):
            notify_error(client, UserError("a plan is being made; wait for it to show, then press Plan it again"))
            return
        self.plan_button.disabled = True
        self._later(self._plan, client)

    def _plan(self, client) -> None:
        try:
            plan = self.controller.plan(self.text.value, self.backend.value)
            self.plan_box.value = plan_text(plan)
            self.plan_steps.content = plan_steps_table(plan)
        except Hulc2Error as exc:
            notify_error(client, exc)
        finally:
            self.plan_button.disabled = False
            self._planning.release()

    def _check_plan(self, client) -> None:
        text = self.plan_box.value
        self.run_plan_button.disabled = self.controller.planned is None or not text.strip()
        if self.run_plan_button.disabled:
            self.plan_steps.content = ""
            return
        try:
            shown = plan_steps_table(self.controller.check_plan(text))
        except Hulc2Error as exc:
            shown = f"{dot(ORANGE)} {markdown_text(exc)}"
        if text == self.plan_box.value:  # not typed on since
            self.plan_steps.content = shown

    def _run_plan(self, client) -> None:
        try:
            config = LoopConfig(**{item.name: item.parse(field.value) for item, field in self.loop_fields.items()})
            self.controller.run_plan(self.plan_box.value, record=self.record.value, config=config)
        except Hulc2Error as exc:
            notify_error(client, exc)
        self._wake.set()

    def _run_chain(self, client) -> None:
        try:
            self.controller.run_chain(int(self.seed.value), record=self.record.value)
        except Hulc2Error as exc:
            notify_error(client, exc)
        self._wake.set()

    # sim thread: only hand the frame over
    def _on_step(self, env, obs, info) -> None:
        if self.controller.running and self.controller.loop.steps % REFRESH_EVERY == 0:
            self._rgb = obs["rgb_static"]
            self._wake.set()

    # the tab's own thread
    def _refresh_loop(self) -> None:
        while not self._closed.is_set():
            self._wake.wait(IDLE_PERIOD_S)
            self._wake.clear()
            try:
                self.refresh()
            except Exception:  # noqa: BLE001 - a drawing problem must not end the refreshes
                logging.getLogger(__name__).exception("the Agent tab could not refresh")

    def refresh(self) -> None:
        """Show the controller's status; the image and the markers while a run acts and once when it ends."""
        status = self.controller.status()
        self._show("models", self.models, models_text(status))
        self._show("status", self.status, status_text(status))
        self._show("chain", self.chain, chain_table(status["chain"]))
        self._show("plan", self.plan, plan_table(status["plan"]))
        running = status["running"]
        idle = not (running or status["loading"])
        if self.stop_button.disabled != idle:
            self.stop_button.disabled = idle
        if running or self._was_running:
            self._draw(self._rgb if self._rgb is not None else self.controller.loop.obs["rgb_static"])
        self._was_running = running

    def _show(self, key: str, handle, content: str) -> None:
        if self._shown.get(key) != content:  # unchanged text is not sent again
            handle.content = content
            self._shown[key] = content

    def _draw(self, rgb: np.ndarray) -> None:
        shown = self.controller.prediction()
        self.frame = rgb
        if shown is None:
            self.image.image = rgb
            self.marker.visible = self.target_marker.visible = False
            return
        prediction, target = shown
        self.image.image = overlay(rgb, prediction, target)
        if self._shown.get("target") is not target:
            self.marker.position, self.target_marker.position = as_tuple(target.world), as_tuple(target.target)
            self.marker.visible = self.target_marker.visible = True
            self._shown["target"] = target
