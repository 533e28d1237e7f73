"""Train tab: get the data ready, launch training on the recordings, follow it live, pick the checkpoint in use.

The Data folder shows what the recordings folder holds for training (data_panel.py), refreshed whenever the
store, the labels file or the folder changes (the data watch, about once a second), and runs auto-annotation
and label extraction in the background with their progress (data_jobs.py). The Model dropdown picks the kind
(hulc2_app/model_kinds.py MODEL_KINDS); the form is made from that kind's settings (its config dataclasses' fields, the same ones
`hulc2-app train <kind>` takes as flags) and the runs table compares that kind's runs by their kept validation
figures, saying which is active and why. The curves and the status follow the job, whatever kind the dropdown
shows meanwhile.
"""

from __future__ import annotations

import dataclasses
import html
import math
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import viser

from hulc2_app.config import DATA
from hulc2_app.errors import Hulc2Error
from hulc2_app.model_kinds import MODEL_KINDS
from hulc2_app.training.model_kind import Metric, ModelKind
from hulc2_app.training.run_folder import Run
from hulc2_app.training.settings import FormItem
from hulc2_app.ui.data_jobs import DataJob
from hulc2_app.ui.data_panel import DataFacts, data_markdown
from hulc2_app.ui.errors import UserError, notify_error
from hulc2_app.ui.images import code
from hulc2_app.ui.models import ModelsController
from hulc2_app.ui.train_job import TrainingJob
from hulc2_app.untrusted import markdown_text
from hulc2_app.wording import figure, plural

FIRST_KIND = "affordance"  # the form a new page starts with: the model the policy's static encoder comes from
LOG_LINES = 12
PLOT_COLOURS = ("#1c7ed6", "#f08c00", "#2f9e44")  # the validation metrics' curves, each on its own axis
STATES = {"running": "Training", "done": "Finished", "failed": "Failed", "cancelled": "Cancelled"}
# (top, right, bottom, left) px: viser's default top of 0 draws the top tick label half outside the plot
PLOT_PADDING = (12, 24, 0, 0)
LONE_POINT_SPAN = 0.1  # a validation plot's axes reach 10% of their span (or of the value, for one point) past it
# the log wraps its lines and scrolls past a few (a code block cuts a line at the panel's edge)
LOG_STYLE = "white-space:pre-wrap;overflow-wrap:anywhere;max-height:16em;overflow-y:auto;font-size:12px;margin:0"


def no_points(series: int) -> tuple[np.ndarray, ...]:
    """Data for a uPlot with nothing to show yet: one NaN point, which draws nothing. (viser 1.1 never
    draws a plot that was created with zero-length arrays, even after its data is set.)"""
    return (np.zeros(1), *(np.full(1, np.nan) for _ in range(series)))


def plot_scales(x: Sequence[float], ys: Mapping[str, Sequence[float]]) -> dict:
    """uPlot scales for curves against x with one y scale per key, each axis spanning its values with a margin
    (at least +-1 on the x axis): uPlot's automatic range says little for one point (from 0 to about twice the
    value; 0 to 100 for a value of 0), and a plot once given a range keeps it when told to go automatic."""
    if not len(x):
        return {"x": {"time": False, "auto": True}, **{key: {"auto": True} for key in ys}}
    return {"x": {"time": False, "auto": False, "range": _around(x, 1.0)},
            **{key: {"auto": False, "range": _around(values, 1e-3)} for key, values in ys.items()}}


def _around(values: Sequence[float], least: float) -> tuple[float, float]:
    low, high = float(min(values)), float(max(values))
    pad = max((high - low) * LONE_POINT_SPAN, abs(high) * LONE_POINT_SPAN, least)
    return low - pad, high + pad


def _set_scales(plot: Any, scales: dict) -> None:
    """New scales rebuild the plot in the browser (viser sends a dict whether or not it changed): only on a change."""
    if plot.scales != scales:
        plot.scales = scales


def log_html(lines: Sequence[str]) -> str:
    """The job's log lines as wrapped, scrolling preformatted text (escaped: the lines are the child's output)."""
    return f'<pre style="{LOG_STYLE}">{html.escape(chr(10).join(lines))}</pre>' if lines else ""


def runs_markdown(kind: ModelKind, runs: Sequence[Run], active: Run | None, reason: str | None) -> str:
    """A kind's runs side by side: their kept validation figures, how many validations they had, which one is
    active and why, and why a broken one cannot be used. Names, figures and problems come from the run folders:
    shown as text, each in its cell, a figure that is no number as "-"."""
    if not runs:
        return f"No {kind.name} runs yet in `models/`."
    figures = kind.figures
    lines = ["| run | " + " | ".join(m.heading for m in figures) + " | kept / validations | |",
             "|---" + "|---:" * (len(figures) + 1) + "|---|"]
    for r in runs[:12]:
        values = " | ".join(_kept_figure(r.best, m) for m in figures)
        kept = markdown_text(f"{kind.at(r.best)} / {len(r.history)}") if r.best and kind.axis in r.best else "-"
        if active is not None and r.name == active.name:
            mark = f"**active** ({markdown_text(reason)})"
        elif not r.usable:
            mark = f"unusable: {markdown_text(r.problem)}"
        else:
            mark = ""
        lines.append(f"| {markdown_text(r.name)} | {values} | {kept} | {mark} |")
    return "\n".join(lines)


def _kept_figure(best: dict | None, metric: Metric) -> str:
    """A kept evaluation's figure as the table shows it; "-" when metrics.json has no finite number for it."""
    value = (best or {}).get(metric.key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return "-"
    return figure(value * metric.scale)


def add_form_field(server: viser.ViserServer, item: FormItem) -> Any:
    """The GUI handle for one setting: a dropdown of its choices, else a slider or a number box."""
    form = item.form
    if form.choices:
        return server.gui.add_dropdown(form.label, options=tuple(map(str, form.choices)),
                                       initial_value=str(item.initial))
    if form.slider:
        return server.gui.add_slider(form.label, min=form.low, max=form.high, step=form.step,
                                     initial_value=item.initial)
    return server.gui.add_number(form.label, initial_value=item.initial, min=form.low, max=form.high, step=form.step)


def _outcome(job: DataJob) -> str:
    """What a finished data job did, in a few words."""
    result = job.result or {}
    if "added" in result:  # an AutoReport
        return (f"{plural(result['added'], 'window')} added over {plural(result['recordings'], 'recording')} "
                f"({plural(result['candidates'], 'candidate')} judged)")
    return (f"{plural(result.get('labelled_frames', 0), 'labelled frame')} in "
            f"{plural(result.get('windows', 0), 'window')}, saved to {code(Path(result.get('saved', '')).name)}")


def data_job_text(job: DataJob) -> str:
    """A data job's line: its progress, or how it ended, and the recordings it skipped (their names and
    problems, and the job's error, as text: they come from the files)."""
    if job.running:
        line = f"**{job.name}** · {100 * job.progress:.0f}% · {markdown_text(job.text)}"
    elif job.error is not None:
        line = f"**{job.name} failed:** {markdown_text(job.error)}"
    else:
        line = f"**{job.name} finished** · {_outcome(job)}"
    if job.skipped:
        line += "\n\nSkipped (the rest went on): " + "; ".join(map(markdown_text, job.skipped))
    return line


def training_text(job: TrainingJob) -> str:
    """The training job's status line: state, run name, progress, the last validation and an error (the run's
    name was typed and the error is the child's output: as text)."""
    kind = job.kind
    line = f"**{STATES[job.state]}** {kind.name} {code(job.name)} · {100 * job.progress:.0f}%"
    if job.state == "running" and job.phase:
        line += f" · {markdown_text(job.phase)}"
    if job.evals:
        last = job.evals[-1]
        line += f" · {kind.at(last)}: " + ", ".join(m.show(last) for m in kind.metrics)
    if job.error:
        line += f"\n\n**Error:** {markdown_text(job.error)}"
    return line


def folders_text(recordings_dir: Path, windows: int, models_dir: Path) -> str:
    """The line over the Data folder: where the data is read from and the runs go."""
    return (f"Data: {code(recordings_dir)} · {plural(windows, 'annotated window')} · "
            f"runs go to {code(f'{models_dir}/')}")


class TrainTab:
    def __init__(self, server: viser.ViserServer, models: ModelsController) -> None:
        self.server = server
        self.models = models
        # the form and the metric plot are rebuilt from GUI callbacks and from the job's reader threads
        self._lock = threading.RLock()
        self.kind = MODEL_KINDS[FIRST_KIND]  # the kind the form and the runs list show
        self._values: dict[str, dict[str, Any]] = {}  # each kind's form values, kept while another kind is shown
        self.items: list[FormItem] = []
        self.inputs: dict[str, Any] = {}  # the shown kind's GUI handles, by setting name
        self.data = server.gui.add_markdown("")
        self._facts = DataFacts(models.recordings_dir, models.store)
        self._data_lock = threading.Lock()  # the watch and the jobs' threads redraw the data panel
        self._data_client: Any = None  # the browser that started the data job (its errors go there)
        with server.gui.add_folder("Data"):
            self.data_panel = server.gui.add_markdown("")
            self.fraction = server.gui.add_number("Windows per frame", initial_value=DATA.annotate_fraction,
                                                  min=0.001, max=1.0, step=0.001, hint="CALVIN annotates 1% (0.01)")
            self.annotate_seed = server.gui.add_number("Annotation seed", initial_value=0, min=0, step=1)
            self.annotate = server.gui.add_button("Auto-annotate")
            self.annotate.on_click(lambda event: self._auto_annotate(event.client))
            self.horizon = server.gui.add_number("Label horizon (frames)", initial_value=DATA.label_horizon, min=1,
                                                 max=600, step=1, hint="frames labelled before an interaction (2 s)")
            self.extract = server.gui.add_button("Extract labels")
            self.extract.on_click(lambda event: self._extract_labels(event.client))
            self.data_progress = server.gui.add_progress_bar(0.0, color="teal", visible=False)
            self.data_status = server.gui.add_markdown("")
        with server.gui.add_folder("New run"):
            self.model = server.gui.add_dropdown("Model", options=tuple(MODEL_KINDS), initial_value=self.kind.name)
            self.name = server.gui.add_text("Run name", initial_value="", hint="")
            self.settings = server.gui.add_folder(None)  # holds the kind's settings in place when they are rebuilt
            self.start = server.gui.add_button("Start training", color="green")
            self.start.on_click(lambda event: self._start(event.client))
        self._show_form()
        self.cancel = server.gui.add_button("Cancel training", color="red", disabled=True)
        self.cancel.on_click(lambda event: self._cancel(event.client))
        self.progress = server.gui.add_progress_bar(0.0, color="teal")
        self.status = server.gui.add_markdown("No training running.")
        self.loss_plot = server.gui.add_uplot(
            no_points(1), ({"label": "step"}, {"label": "training loss", "stroke": "#d6336c", "width": 2}),
            title="Training loss", scales={"x": {"time": False, "auto": True}, "y": {"auto": True}}, aspect=2.0,
            padding=PLOT_PADDING)
        self.curves = server.gui.add_folder(None)  # holds the metric plot in place when another kind's replaces it
        self.metric_plot: Any = None
        self.plotted: ModelKind | None = None  # the kind whose metrics the plot has series for
        self._plot_for(self.kind)
        self.log = server.gui.add_html("")
        with server.gui.add_folder("Runs"):
            self.runs = server.gui.add_dropdown("Run", options=("(none)",))
            self.use = server.gui.add_button(self.kind.use)
            self.use.on_click(lambda event: self._use(event.client))
            self.table = server.gui.add_markdown("")
        self._listed: tuple[str, dict[str, str]] = (self.kind.name, {})  # (kind, run name by label) in the dropdown
        self.model.on_update(lambda _: self._choose_kind(MODEL_KINDS[self.model.value]))
        models.job_listeners.append(self._on_job)
        models.data.listeners.append(self._on_data)
        models.data.watch(models.folder_times, self.refresh_runs)  # a run trained or chosen elsewhere shows too
        self.refresh_runs()
        self.refresh_data()

    def _show_form(self) -> None:
        """The shown kind's settings in the form (each at its default, or as last edited)."""
        with self._lock:
            for handle in self.inputs.values():
                handle.remove()
            kept = self._values.get(self.kind.name, {})
            self.items = self.kind.form()
            with self.settings:
                self.inputs = {item.name: add_form_field(self.server, dataclasses.replace(
                    item, initial=kept.get(item.name, item.initial))) for item in self.items}
            self.name.hint = f"empty: {self.kind.name}-<date-time>"

    def _choose_kind(self, kind: ModelKind) -> None:
        with self._lock:
            if kind is self.kind:
                return
            self._values[self.kind.name] = {name: handle.value for name, handle in self.inputs.items()}
            self.kind = kind
            self._show_form()
            self.use.label = kind.use
            if self.models.job is None:  # no run's curves to keep: the chosen kind's empty axes
                self._plot_for(kind)
        self.refresh_runs()

    def _plot_for(self, kind: ModelKind) -> None:
        """A metric plot with the kind's series (a uPlot's series are fixed once drawn, so another kind's plot
        replaces it)."""
        with self._lock:
            if self.plotted is kind:
                return
            if self.metric_plot is not None:
                self.metric_plot.remove()
            metrics = kind.metrics
            with self.curves:
                self.metric_plot = self.server.gui.add_uplot(
                    no_points(len(metrics)),
                    ({"label": kind.axis}, *({"label": f"{m.label} ({m.unit})", "scale": m.unit, "width": 2,
                                              "stroke": PLOT_COLOURS[i % len(PLOT_COLOURS)]}
                                             for i, m in enumerate(metrics))),
                    title="Validation (held-out paraphrases)", scales=plot_scales((), {m.unit: () for m in metrics}),
                    axes=({}, *({"scale": m.unit, "label": m.unit, **({"side": 1} if i else {})}
                                for i, m in enumerate(metrics))), aspect=2.0, padding=PLOT_PADDING)
            self.plotted = kind

    def refresh_runs(self) -> None:
        """The runs dropdown and table: the runs of the kind the Model dropdown shows."""
        with self._lock:
            kind = self.kind
        runs = self.models.runs(kind.name)
        active = self.models.active_run(kind.name)
        names = {r.label: r.name for r in runs}
        with self._lock:
            if kind is not self.kind:
                return  # the dropdown moved on meanwhile; its own refresh lists the runs
            self._listed = (kind.name, names)
            current = self.runs.value
            self.runs.options = tuple(names) or ("(none)",)
            if active is not None:
                self.runs.value = active.label
            elif current in names:
                self.runs.value = current
        self.table.content = runs_markdown(kind, runs, active, self.models.active_reason(kind.name))

    # ---------------------------------------------------------------- data
    def refresh_data(self) -> None:
        """The data line and panel from the folder, the store and the labels file as they are now."""
        with self._data_lock:
            summary = self._facts.summary()
            self.data.content = folders_text(self.models.recordings_dir, summary.windows, self.models.models_dir)
            self.data_panel.content = data_markdown(summary)

    def _auto_annotate(self, client) -> None:
        self._start_data_job(client, lambda: self.models.data.auto_annotate(float(self.fraction.value),
                                                                             int(self.annotate_seed.value)))

    def _extract_labels(self, client) -> None:
        self._start_data_job(client, lambda: self.models.data.extract_labels(int(self.horizon.value)))

    def _start_data_job(self, client, start) -> None:
        """Start a data job for a browser, whose errors then go to it (a refused start leaves the running job's)."""
        previous, self._data_client = self._data_client, client  # before the start: a job may fail at once
        try:
            self._show_data_job(start())
        except (Hulc2Error, TypeError, ValueError) as exc:  # TypeError, ValueError: a value the form cannot parse
            self._data_client = previous
            notify_error(client, exc)

    def _on_data(self, job: DataJob | None) -> None:
        """From the data watch (None: the data changed) and the data job's thread (its progress, its end)."""
        if job is None:
            self.refresh_data()
            return
        self._show_data_job(job)
        if not job.running:
            self.refresh_data()
            if job.error is not None:
                notify_error(self._data_client, job.error)

    def _show_data_job(self, job: DataJob) -> None:
        self.data_progress.visible = True
        self.data_progress.value = 100.0 * job.progress
        self.annotate.disabled = self.extract.disabled = job.running
        self.data_status.content = data_job_text(job)

    def _start(self, client) -> None:
        with self._lock:
            kind, items, inputs = self.kind, self.items, self.inputs
        try:
            settings = {item.name: item.parse(inputs[item.name].value) for item in items}
            job = self.models.start_training(name=self.name.value, kind=kind.name, **settings)
        except (Hulc2Error, TypeError, ValueError) as exc:  # TypeError, ValueError: a value the form cannot parse
            notify_error(client, exc)
            return
        self.start.disabled, self.cancel.disabled = True, False
        with self._lock:  # the previous run's curves go
            self._plot_for(kind)
            self.loss_plot.data, self.metric_plot.data = no_points(1), no_points(len(kind.metrics))
            _set_scales(self.metric_plot, plot_scales((), {m.unit: () for m in kind.metrics}))
        self._on_job(job)

    def _cancel(self, client) -> None:
        try:
            self.models.cancel_training()
        except UserError as exc:
            notify_error(client, exc)

    def _use(self, client) -> None:
        with self._lock:
            kind, names = self._listed
            name = names.get(self.runs.value)
        if name is None:
            notify_error(client, UserError(f"no {kind} run to use yet: train one first"))
            return
        try:
            self.models.set_active_run(name, kind)
        except UserError as exc:
            notify_error(client, exc)
            return
        self.refresh_runs()

    def _on_job(self, job: TrainingJob) -> None:
        """Runs in the job's reader threads: the GUI handles are safe to set from any thread."""
        kind = job.kind
        self.progress.value = 100.0 * job.progress
        self.status.content = training_text(job)
        if job.losses:
            steps, losses = zip(*job.losses, strict=True)
            self.loss_plot.data = (np.array(steps, float), np.array(losses, float))  # automatic scales: many points
        with self._lock:
            self._plot_for(kind)
            if job.evals:
                x = [e[kind.axis] for e in job.evals]
                ys = {m.unit: [e[m.key] * m.scale for e in job.evals] for m in kind.metrics}
                _set_scales(self.metric_plot, plot_scales(x, ys))
                self.metric_plot.data = (np.array(x, float), *(np.array(v, float) for v in ys.values()))
        self.log.content = log_html(list(job.log)[-LOG_LINES:])
        if not job.running:
            self.start.disabled, self.cancel.disabled = False, True
            self.refresh_runs()
        elif job.evals:
            self.refresh_runs()
