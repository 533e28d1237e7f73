"""Train tab: launch training on the recordings, follow it live, pick the checkpoint in use.

The form is made from the model kind's settings (train_job.KINDS, the config dataclasses' fields), the
same ones `hulc2-app train <kind>` takes as flags.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import viser

from hulc2_app.errors import Hulc2Error
from hulc2_app.training.settings import FormItem
from hulc2_app.ui.errors import UserError, notify_error
from hulc2_app.ui.models import ModelsController
from hulc2_app.ui.train_job import KINDS, TrainingJob

KIND = "affordance"  # the one kind so far; the policy adds a choice
LOG_LINES = 12
PLOT_COLOURS = ("#1c7ed6", "#f08c00", "#2f9e44")  # the validation metrics' curves, each on its own axis
STATES = {"running": "Training", "done": "Finished", "failed": "Failed", "cancelled": "Cancelled"}


def no_points(series: int) -> tuple[np.ndarray, ...]:
    """Data for a uPlot with nothing to show yet: one NaN point, which draws nothing. (viser 1.1 never
    draws a plot that was created with zero-length arrays, even after its data is set.)"""
    return (np.zeros(1), *(np.full(1, np.nan) for _ in range(series)))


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


class TrainTab:
    def __init__(self, server: viser.ViserServer, models: ModelsController) -> None:
        self.server = server
        self.models = models
        self.kind = KINDS[KIND]
        self.data = server.gui.add_markdown("")
        with server.gui.add_folder("New run"):
            self.name = server.gui.add_text("Run name", initial_value="", hint=f"empty: {KIND}-<date-time>")
            self.items = self.kind.form()
            self.inputs = {item.name: add_form_field(server, item) for item in self.items}  # by setting name
            self.start = server.gui.add_button("Start training", color="green")
            self.start.on_click(lambda event: self._start(event.client))
        self.cancel = server.gui.add_button("Cancel training", color="red", disabled=True)
        self.cancel.on_click(lambda event: self._cancel(event.client))
        self.progress = server.gui.add_progress_bar(0.0, color="teal")
        self.status = server.gui.add_markdown("No training running.")
        self.loss_plot = server.gui.add_uplot(
            no_points(1), ({"label": "step"}, {"label": "training loss", "stroke": "#d6336c", "width": 2}),
            title="Training loss", scales={"x": {"time": False, "auto": True}, "y": {"auto": True}}, aspect=2.0)
        self.metric_plot = server.gui.add_uplot(
            no_points(len(self.kind.metrics)),
            ({"label": "epoch"}, *({"label": f"val {m.unit}", "stroke": PLOT_COLOURS[i % len(PLOT_COLOURS)],
                                    "scale": m.unit, "width": 2} for i, m in enumerate(self.kind.metrics))),
            title="Validation error (held-out paraphrases)",
            scales={"x": {"time": False, "auto": True}, **{m.unit: {"auto": True} for m in self.kind.metrics}},
            axes=({}, *({"scale": m.unit, "label": m.unit, **({"side": 1} if i else {})}
                        for i, m in enumerate(self.kind.metrics))), aspect=2.0)
        self.log = server.gui.add_markdown("")
        with server.gui.add_folder("Runs"):
            self.runs = server.gui.add_dropdown("Run", options=("(none)",))
            self.use = server.gui.add_button("Use for predictions")
            self.use.on_click(lambda event: self._use(event.client))
            self.table = server.gui.add_markdown("")
        models.job_listeners.append(self._on_job)
        self.refresh_runs()

    def refresh_runs(self) -> None:
        runs = self.models.runs()
        active = self.models.active_run()
        self._run_names = {r.label: r.name for r in runs}
        current = self.runs.value
        self.runs.options = tuple(self._run_names) or ("(none)",)
        if active is not None:
            self.runs.value = active.label
        elif current in self._run_names:
            self.runs.value = current
        metrics = self.kind.metrics
        lines = ["| run | " + " | ".join(m.unit for m in metrics) + " | epochs | |", "|---" * (len(metrics) + 3) + "|"]
        for r in runs[:12]:
            figures = " | ".join(f"{r.best[m.key] * m.scale:.1f}" if r.best and m.key in r.best else "-"
                                 for m in metrics)
            mark = "**active**" if active is not None and r.name == active.name else ("unusable" if not r.usable else "")
            lines.append(f"| {r.name} | {figures} | {len(r.history)} | {mark} |")
        self.table.content = "\n".join(lines) if runs else "No runs yet in `models/`."
        windows = len(self.models.store.windows())
        self.data.content = (f"Data: `{self.models.recordings_dir}` · {windows} annotated windows · "
                             f"runs go to `{self.models.models_dir}/`")

    def _start(self, client) -> None:
        try:
            settings = {item.name: item.parse(self.inputs[item.name].value) for item in self.items}
            job = self.models.start_training(name=self.name.value, kind=self.kind.name, **settings)
        except (Hulc2Error, TypeError, ValueError) as exc:  # TypeError, ValueError: a value the form cannot parse
            notify_error(client, exc)
            return
        self.start.disabled, self.cancel.disabled = True, False
        # the previous run's curves go
        self.loss_plot.data, self.metric_plot.data = no_points(1), no_points(len(self.kind.metrics))
        self._on_job(job)

    def _cancel(self, client) -> None:
        try:
            self.models.cancel_training()
        except UserError as exc:
            notify_error(client, exc)

    def _use(self, client) -> None:
        name = self._run_names.get(self.runs.value)
        if name is None:
            notify_error(client, UserError("no run to use yet: train one first"))
            return
        try:
            self.models.set_active_run(name)
        except UserError as exc:
            notify_error(client, exc)
            return
        self.refresh_runs()

    def _on_job(self, job: TrainingJob) -> None:
        """Runs in the job's reader threads: the GUI handles are safe to set from any thread."""
        self.progress.value = 100.0 * job.progress
        line = f"**{STATES[job.state]}** `{job.name}` · {100 * job.progress:.0f}%"
        if job.evals:
            last = job.evals[-1]
            line += f" · epoch {last['epoch']}: " + ", ".join(f"{last[m.key] * m.scale:.1f} {m.unit}"
                                                              for m in job.kind.metrics)
        if job.error:
            line += f"\n\n**Error:** {job.error}"
        self.status.content = line
        if job.losses:
            steps, losses = zip(*job.losses, strict=True)
            self.loss_plot.data = (np.array(steps, float), np.array(losses, float))
        if job.evals:
            self.metric_plot.data = (np.array([e["epoch"] for e in job.evals], float),
                                     *(np.array([e[m.key] * m.scale for e in job.evals], float) for m in job.kind.metrics))
        self.log.content = "```\n" + "\n".join(list(job.log)[-LOG_LINES:]) + "\n```" if job.log else ""
        if not job.running:
            self.start.disabled, self.cancel.disabled = False, True
            self.refresh_runs()
        elif job.evals:
            self.refresh_runs()
