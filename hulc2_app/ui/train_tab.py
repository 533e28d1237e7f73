"""Train tab: launch affordance training on the recordings, follow it live, pick the checkpoint in use."""

from __future__ import annotations

import numpy as np
import viser

from hulc2_app.affordance.config import AffordanceConfig, TrainConfig
from hulc2_app.ui.controller import AppController, UserError
from hulc2_app.ui.teleop_tab import notify_error
from hulc2_app.ui.train_job import TrainingJob

SIZES = ("64", "96", "128", "160")
WIDTHS = ("8", "16", "32", "64")
LOG_LINES = 12
STATES = {"running": "Training", "done": "Finished", "failed": "Failed", "cancelled": "Cancelled"}


def no_points(series: int) -> tuple[np.ndarray, ...]:
    """Data for a uPlot with nothing to show yet: one NaN point, which draws nothing. (viser 1.1 never
    draws a plot that was created with zero-length arrays, even after its data is set.)"""
    return (np.zeros(1), *(np.full(1, np.nan) for _ in range(series)))


class TrainTab:
    def __init__(self, server: viser.ViserServer, controller: AppController) -> None:
        self.server = server
        self.controller = controller
        self.data = server.gui.add_markdown("")
        with server.gui.add_folder("New run"):
            self.name = server.gui.add_text("Run name", initial_value="", hint="empty: affordance-<date-time>")
            self.fraction = server.gui.add_slider("Data fraction", min=0.05, max=1.0, step=0.05,
                                                  initial_value=TrainConfig.data_fraction)
            self.val_fraction = server.gui.add_slider("Validation share", min=0.1, max=0.5, step=0.05,
                                                      initial_value=TrainConfig.val_fraction)
            self.epochs = server.gui.add_number("Epochs", initial_value=TrainConfig.epochs, min=1, max=1000, step=1)
            # a budget by default: the 30 minutes, so a run started here cannot hold the cores all day
            self.minutes = server.gui.add_number("Minutes (0: no limit)", initial_value=30.0, min=0.0, step=1.0)
            self.size = server.gui.add_dropdown("Image size", options=SIZES,
                                                initial_value=str(AffordanceConfig.image_size))
            self.width = server.gui.add_dropdown("Width", options=WIDTHS, initial_value=str(AffordanceConfig.width))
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
            no_points(2),
            ({"label": "epoch"}, {"label": "val px", "stroke": "#1c7ed6", "scale": "px", "width": 2},
             {"label": "val cm", "stroke": "#f08c00", "scale": "cm", "width": 2}),
            title="Validation error (held-out paraphrases)",
            scales={"x": {"time": False, "auto": True}, "px": {"auto": True}, "cm": {"auto": True}},
            axes=({}, {"scale": "px", "label": "px"}, {"scale": "cm", "side": 1, "label": "cm"}), aspect=2.0)
        self.log = server.gui.add_markdown("")
        with server.gui.add_folder("Runs"):
            self.runs = server.gui.add_dropdown("Run", options=("(none)",))
            self.use = server.gui.add_button("Use for predictions")
            self.use.on_click(lambda event: self._use(event.client))
            self.table = server.gui.add_markdown("")
        controller.models.job_listeners.append(self._on_job)
        self.refresh_runs()

    def refresh_runs(self) -> None:
        runs = self.controller.models.runs()
        active = self.controller.models.active_run()
        self._run_names = {r.label: r.name for r in runs}
        current = self.runs.value
        self.runs.options = tuple(self._run_names) or ("(none)",)
        if active is not None:
            self.runs.value = active.label
        elif current in self._run_names:
            self.runs.value = current
        lines = ["| run | px | cm | epochs | |", "|---|---|---|---|---|"]
        for r in runs[:12]:
            px = f"{r.best['val_pixel_error']:.1f}" if r.best else "-"
            cm = f"{100 * r.best['val_depth_error_m']:.1f}" if r.best else "-"
            mark = "**active**" if active is not None and r.name == active.name else ("unusable" if not r.usable else "")
            lines.append(f"| {r.name} | {px} | {cm} | {len(r.history)} | {mark} |")
        self.table.content = "\n".join(lines) if runs else "No runs yet in `models/`."
        windows = len(self.controller.store.windows())
        self.data.content = (f"Data: `{self.controller.recordings_dir}` · {windows} annotated windows · "
                             f"runs go to `{self.controller.models.models_dir}/`")

    def _start(self, client) -> None:
        minutes = float(self.minutes.value)
        try:
            job = self.controller.models.start_training(
                name=self.name.value, data_fraction=float(self.fraction.value), epochs=int(self.epochs.value),
                minutes=minutes if minutes > 0 else None, size=int(self.size.value), width=int(self.width.value),
                val_fraction=float(self.val_fraction.value))
        except (UserError, TypeError, ValueError) as exc:
            notify_error(client, exc)
            return
        self.start.disabled, self.cancel.disabled = True, False
        self.loss_plot.data, self.metric_plot.data = no_points(1), no_points(2)  # the previous run's curves go
        self._on_job(job)

    def _cancel(self, client) -> None:
        try:
            self.controller.models.cancel_training()
        except UserError as exc:
            notify_error(client, exc)

    def _use(self, client) -> None:
        name = self._run_names.get(self.runs.value)
        if name is None:
            notify_error(client, UserError("no run to use yet: train one first"))
            return
        try:
            self.controller.models.set_active_run(name)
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
            line += (f" · epoch {last['epoch']}: {last['val_pixel_error']:.1f} px, "
                     f"{100 * last['val_depth_error_m']:.1f} cm")
        if job.error:
            line += f"\n\n**Error:** {job.error}"
        self.status.content = line
        if job.losses:
            steps, losses = zip(*job.losses, strict=True)
            self.loss_plot.data = (np.array(steps, float), np.array(losses, float))
        if job.evals:
            self.metric_plot.data = (np.array([e["epoch"] for e in job.evals], float),
                                     np.array([e["val_pixel_error"] for e in job.evals], float),
                                     np.array([100 * e["val_depth_error_m"] for e in job.evals], float))
        self.log.content = "```\n" + "\n".join(list(job.log)[-LOG_LINES:]) + "\n```" if job.log else ""
        if not job.running:
            self.start.disabled, self.cancel.disabled = False, True
            self.refresh_runs()
        elif job.evals:
            self.refresh_runs()
