"""Checkpoint files any model kind writes and reads: model.pt as plain float16 tensors, and the kept evaluation.

model.pt is a state_dict saved in float16 on the CPU (half the size, no measurable change in the predictions),
written atomically. It is read with weights_only (never unpickled freely: a file with code in it is refused, its
code never run) and lazily, and refused unless its names and shapes are exactly the model's. A run's
metrics.json, when it has one, must hold a finite number for each figure its kind lists runs by.
"""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import torch

from hulc2_app.errors import Hulc2Error
from hulc2_app.training.run_folder import BEST, read_json, write_atomically


class CheckpointError(Hulc2Error, RuntimeError):
    """A checkpoint folder that cannot be used; the message says why."""


def save_weights(model: torch.nn.Module, path: str | Path) -> None:
    """Write a state_dict in float16 on the CPU (whatever the device it trained on), atomically (a run
    cancelled mid-write keeps its previous weights)."""
    state = {k: (v.half() if v.is_floating_point() else v).cpu() for k, v in model.state_dict().items()}
    write_atomically(path, lambda f: torch.save(state, f))


def read_weights(path: str | Path) -> dict[str, torch.Tensor]:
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
    _check_fits(model, read_weights(path), Path(path))


def load_weights(model: torch.nn.Module, path: str | Path) -> None:
    """Load model.pt into the model; CheckpointError if it is no plain state_dict or does not fit the model."""
    state = read_weights(path)
    _check_fits(model, state, Path(path))
    model.load_state_dict(state)  # copies into the model's float32 parameters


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
