"""What a kind of model is to the app, in one place: its training command and settings, how its runs are found
and chosen, and how its evaluations read. Each kind defines one (affordance/runs.py, policy/runs.py,
policy/gripper_encoder.py); hulc2_app/model_kinds.py lists them for the CLI and the Train tab."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from hulc2_app.training.run_folder import RunKind
from hulc2_app.training.settings import FormItem, form_items


@dataclass(frozen=True)
class Metric:
    """A validation figure a model's eval events carry, as the Train tab shows it (value x scale, in unit)."""

    key: str
    label: str
    unit: str
    scale: float = 1.0

    def show(self, event: dict) -> str:
        return f"{self.label} {event[self.key] * self.scale:.1f} {self.unit}"

    @property
    def heading(self) -> str:
        """The figure's name with its unit, as a table's column says it."""
        return f"{self.label} ({self.unit})" if self.unit else self.label


@dataclass(frozen=True)
class ModelKind:
    """A model kind: trained by `hulc2-app train <command>` with the settings of `configs`, its runs listed and
    chosen by `runs`, its evaluations read by `metrics`; the CLI and the Train tab take all of it from here."""

    name: str  # config.json's "kind" and active.json's key
    command: str  # `hulc2-app train <command>`
    runs: RunKind  # how its runs are listed, checked and chosen
    use: str  # what its active run is for, as the runs table's button says it
    configs: tuple[type, ...]  # the config dataclasses whose settings the command takes
    build: Callable[[Mapping[str, Any]], Any]  # settings by field name -> the checked config (ConfigError)
    metrics: tuple[Metric, ...]  # what its evaluations report, shown in the log and the plot
    # what the runs table compares runs by: the metrics and what else a kept evaluation holds
    figures: tuple[Metric, ...]
    # the eval events' count their curves are drawn against: the affordance model validates after an epoch, the
    # policy every few hundred steps (several times an epoch)
    axis: str = "epoch"

    def form(self) -> list[FormItem]:
        """The settings the Train tab's form shows, with the values it starts at."""
        return form_items(*self.configs)

    def at(self, event: dict) -> str:
        """Where in the run an eval event is: "epoch 3" or "step 500"."""
        return f"{self.axis} {event[self.axis]}"

    def describe(self, event: dict) -> str:
        """One log line for an eval event."""
        figures = ", ".join(m.show(event) for m in self.metrics)
        return f"{self.at(event)}: train loss {event['train_loss']:.3f}, validation {figures} ({event['elapsed_s']:.0f} s)"
