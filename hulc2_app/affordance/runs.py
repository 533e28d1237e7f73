"""Affordance runs on disk: the kind's config.json and model, the runs in a models folder and the active one.

A run folder (models/<run>/, written by training/run_folder.py) holds config.json (format version, model
and training settings), model.pt (float16 weights, training/checkpoint.py), metrics.jsonl (one line per
evaluation) and metrics.json (the kept evaluation). models/active.json names the run the app predicts with
(its "affordance" key; the policy's runs share the folder and the file, training/run_folder.py RunKind);
without a choice the usable run with the best kept evaluation is active, so a new run never replaces a
better one unless the user chooses it. A run is usable when its model.pt is a plain tensor file whose
weights fit the model config.json describes, and its metrics.json, if it has one, holds the figures the
runs are listed by.
"""

from __future__ import annotations

from pathlib import Path

import torch

from hulc2_app.affordance.config import AffordanceConfig, TrainConfig, training_config
from hulc2_app.affordance.model import AffordanceNet
from hulc2_app.training.checkpoint import CheckpointError, check_kept, check_weights, kept_figure, read_weights
from hulc2_app.training.model_kind import Metric, ModelKind
from hulc2_app.training.run_folder import CONFIG, WEIGHTS, RunKind, read_run_config
from hulc2_app.training.run_folder import Run as Run  # an affordance run is the shared Run

FORMAT_VERSION = 1
KIND = "affordance"  # config.json's "kind": models/ also holds policies and their encoders
FIGURES = ("val_pixel_error", "val_depth_error_m")  # what the runs list says of a kept evaluation (summary)


def read_config(folder: str | Path) -> dict:
    """A run's config.json, checked to be an affordance checkpoint this version can read."""
    return read_run_config(folder, KIND, FORMAT_VERSION, CheckpointError, "affordance model")


def build_model(meta: dict, folder: str | Path) -> AffordanceNet:
    """The (untrained) model a run's config describes; CheckpointError if this version cannot build it."""
    try:  # runs saved before there was a choice of depth head have the reference's
        return AffordanceNet(AffordanceConfig(**{"depth_head": "reference", **meta["model"]}))
    except (KeyError, TypeError, ValueError) as exc:  # ValueError: ConfigError, a value out of range
        raise CheckpointError(f"{Path(folder) / CONFIG} describes a model this version cannot build ({exc}); "
                              "retrain it with `hulc2-app train affordance`") from None


def load_initial_weights(model: torch.nn.Module, folder: str | Path) -> list[str]:
    """Start a model from another run's weights (`train affordance --init`): every weight of the same name and
    shape is copied; returns the names of the model's weights that were not (they keep their fresh values), so
    a new head can start on an old run's encoder. CheckpointError when the run cannot be read."""
    folder = Path(folder)
    read_config(folder)
    state = read_weights(folder / WEIGHTS)
    own = model.state_dict()
    fitting = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(fitting, strict=False)
    return sorted(own.keys() - fitting.keys())


def check_run(folder: str | Path) -> dict:
    """A run's config, once everything predicting needs is known to load: the config, the model it
    describes, weights that fit it (shapes only) and a kept evaluation that can be listed."""
    folder = Path(folder)
    meta = read_config(folder)
    with torch.device("meta"):
        model = build_model(meta, folder)
    check_weights(model, folder / WEIGHTS)
    check_kept(folder, FIGURES)
    return meta


def summary(best: dict) -> str:
    """A kept evaluation in words, as the runs list shows it."""
    return f"{kept_figure(best, 'val_pixel_error')} px  {kept_figure(best, 'val_depth_error_m', 100)} cm"


# runs from before config.json had a kind are affordance runs
RUNS = RunKind(KIND, check_run, CheckpointError, summary, score="score", untagged=True)
read_run, list_runs, active_run, set_active = RUNS.read, RUNS.runs, RUNS.active, RUNS.set_active

_PIXEL, _DEPTH = Metric("val_pixel_error", "pixel error", "px"), Metric("val_depth_error_m", "depth error", "cm", 100.0)
# score: the selection score the kept checkpoint was chosen by (each error over its target, summed)
MODEL = ModelKind("affordance", "affordance", RUNS, "Use for predictions", (TrainConfig, AffordanceConfig),
                  training_config, (_PIXEL, _DEPTH), (_PIXEL, _DEPTH, Metric("score", "score", "")))
