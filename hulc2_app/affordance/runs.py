"""Affordance runs on disk: the checkpoint format, the runs in a models folder and the active one.

A run folder (models/<run>/, written by training/run_folder.py) holds config.json (format version, model
and training settings), model.pt (float16 weights: half the size, no measurable change in the
predictions), metrics.jsonl (one line per evaluation) and metrics.json (the kept evaluation).
models/active.json names the run the app predicts with (its "affordance" key; the policy's runs share the folder
and the file, training/run_folder.py RunKind); without a choice the usable run with the best kept
evaluation is active, so a new run never replaces a better one unless the user chooses it. A
run is usable when its model.pt is a plain tensor file (never unpickled freely: a file with code in it is
refused, its code never run) whose weights fit the model config.json describes, and its metrics.json, if it
has one, holds the figures the runs are listed by.
"""

from __future__ import annotations

import json
import math
import pickle
from pathlib import Path

import torch

from hulc2_app.affordance.config import AffordanceConfig
from hulc2_app.affordance.model import AffordanceNet
from hulc2_app.errors import Hulc2Error
from hulc2_app.training.run_folder import BEST, CONFIG, WEIGHTS, RunKind, read_json, write_atomically
from hulc2_app.training.run_folder import Run as Run  # an affordance run is the shared Run

FORMAT_VERSION = 1
KIND = "affordance"  # config.json's "kind": models/ also holds policies and their encoders
FIGURES = ("val_pixel_error", "val_depth_error_m")  # what the runs list says of a kept evaluation (summary)


class CheckpointError(Hulc2Error, RuntimeError):
    """A checkpoint folder that cannot be used; the message says why."""


def read_config(folder: str | Path) -> dict:
    """A run's config.json, checked to be an affordance checkpoint this version can read."""
    folder = Path(folder)
    config_path, weights = folder / CONFIG, folder / WEIGHTS
    if not config_path.is_file() or not weights.is_file():
        raise CheckpointError(f"{folder} is not an affordance checkpoint (needs config.json and model.pt)")
    try:
        meta = json.loads(config_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{config_path} is not valid JSON ({exc}); retrain the run") from None
    if not isinstance(meta, dict) or meta.get("kind") != KIND or meta.get("format_version") != FORMAT_VERSION:
        version = meta.get("format_version") if isinstance(meta, dict) else None
        raise CheckpointError(
            f"{folder} was written by another version (format {version!r}, this app reads {FORMAT_VERSION}); "
            "retrain it with `hulc2-app train affordance`"
        )
    return meta


def save_weights(model: torch.nn.Module, path: str | Path) -> None:
    """Write a state_dict in float16 on the CPU (whatever the device it trained on), atomically (a run
    cancelled mid-write keeps its previous weights)."""
    state = {k: (v.half() if v.is_floating_point() else v).cpu() for k, v in model.state_dict().items()}
    write_atomically(path, lambda f: torch.save(state, f))


def build_model(meta: dict, folder: str | Path) -> AffordanceNet:
    """The (untrained) model a run's config describes; CheckpointError if this version cannot build it."""
    try:  # runs saved before there was a choice of depth head have the reference's
        return AffordanceNet(AffordanceConfig(**{"depth_head": "reference", **meta["model"]}))
    except (KeyError, TypeError, ValueError) as exc:  # ValueError: ConfigError, a value out of range
        raise CheckpointError(f"{Path(folder) / CONFIG} describes a model this version cannot build ({exc}); "
                              "retrain it with `hulc2-app train affordance`") from None


def _read_weights(path: str | Path) -> dict[str, torch.Tensor]:
    """model.pt's state_dict, read without running anything in it (weights_only) and lazily (mmap: checking
    a run copies no weights); CheckpointError says what is wrong with a file that is not one."""
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except pickle.UnpicklingError:  # weights_only met something other than tensors: code or foreign classes
        raise CheckpointError(_not_a_checkpoint(path, "it is not a plain tensor file; it may contain code, "
                                                      "which is never run")) from None
    except Exception:  # noqa: BLE001 - a damaged archive fails anywhere in torch's reader (RuntimeError, EOFError,
        # OSError, KeyError, AttributeError, ...); its text is about torch internals, so say what it means here
        raise CheckpointError(_not_a_checkpoint(path, "it is damaged, truncated or not a PyTorch file")) from None
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                              for k, v in state.items()):
        raise CheckpointError(_not_a_checkpoint(path, "it holds no state_dict of named tensors"))
    return state


def _not_a_checkpoint(path: Path, why: str) -> str:
    return f"{path} is not a checkpoint of this app ({why}); delete the folder or retrain"


def _check_fits(model: torch.nn.Module, state: dict[str, torch.Tensor], path: Path) -> None:
    """CheckpointError unless the weights have exactly the model's names and shapes."""
    expected = model.state_dict()
    missing, unexpected = expected.keys() - state.keys(), state.keys() - expected.keys()
    reshaped = [k for k in expected.keys() & state.keys() if expected[k].shape != state[k].shape]
    if missing or unexpected or reshaped:
        raise CheckpointError(f"{path} does not match its config.json ({len(missing)} weights missing, "
                              f"{len(unexpected)} unexpected, {len(reshaped)} of another shape); retrain it")


def check_weights(model: torch.nn.Module, path: str | Path) -> None:
    """CheckpointError unless model.pt is a plain state_dict that fits the model (build it on the meta device:
    only names and shapes are compared, no weights copied)."""
    _check_fits(model, _read_weights(path), Path(path))


def load_weights(model: torch.nn.Module, path: str | Path) -> None:
    """Load model.pt into the model; CheckpointError if it is no plain state_dict or does not fit the model."""
    state = _read_weights(path)
    _check_fits(model, state, Path(path))
    model.load_state_dict(state)  # copies into the model's float32 parameters


def load_initial_weights(model: torch.nn.Module, folder: str | Path) -> list[str]:
    """Start a model from another run's weights (`train affordance --init`): every weight of the same name and
    shape is copied; returns the names of the model's weights that were not (they keep their fresh values), so
    a new head can start on an old run's encoder. CheckpointError when the run cannot be read."""
    folder = Path(folder)
    read_config(folder)
    state = _read_weights(folder / WEIGHTS)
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


def _is_number(value: object) -> bool:
    """A finite int or float from a JSON file (a bool is no figure)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def check_kept(folder: str | Path, figures: tuple[str, ...]) -> None:
    """CheckpointError unless the run's metrics.json, when it has one, is a JSON object with a finite number for
    each of the figures its kind lists runs by (a damaged one cannot be listed or ranked)."""
    path = Path(folder) / BEST
    if not path.exists():
        return  # never evaluated: usable, listed last
    best = read_json(path)
    missing = figures if best is None else [key for key in figures if not _is_number(best.get(key))]
    if missing:
        what = ("is not a JSON object (damaged?)" if best is None else
                f"holds no finite number for {', '.join(missing)} (damaged, or the training diverged)")
        raise CheckpointError(f"{path} {what}; retrain the run, or delete that file to use it as never evaluated")


def kept_figure(best: dict, key: str, scale: float = 1.0, decimals: int = 1) -> str:
    """One figure of a kept evaluation for the runs list; "?" where metrics.json has no finite number for it."""
    value = best.get(key)
    return f"{value * scale:.{decimals}f}" if _is_number(value) else "?"


def summary(best: dict) -> str:
    """A kept evaluation in words, as the runs list shows it."""
    return f"{kept_figure(best, 'val_pixel_error')} px  {kept_figure(best, 'val_depth_error_m', 100)} cm"


# runs from before config.json had a kind are affordance runs
RUNS = RunKind(KIND, check_run, CheckpointError, summary, score="score", untagged=True)
read_run, list_runs, active_run, set_active = RUNS.read, RUNS.runs, RUNS.active, RUNS.set_active
