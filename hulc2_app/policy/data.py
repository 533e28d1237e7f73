"""A recordings folder as the policy's training data: per-frame inputs and rel actions as plain arrays, the
play ranges goal windows are drawn from and the language windows, split by time.

Every frame of every recording is one row of `inputs` (recording after recording), so a batch of windows
is one fancy index. For "state" a row is robot_obs and scene_obs from the dataset cache, each Euler angle
as its sine and cosine (state_inputs); for "vision" the frozen encoders' features of the static and gripper
cameras (features.py arrays, through a FeatureSource), and robot_obs so encoded with proprioception. Where
the features come from is the FeatureSource's business: this module only reads arrays.

The split is by time, as the affordance data's: language windows starting in the last `val_fraction` of
a recording validate, worded with their task's held-out paraphrase; play before that point trains. A
training window worded from the catalog may be worded by any of its task's training paraphrases, and a
held-out paraphrase never reaches training (a window that was annotated with one, whatever its case or
final stop, is reworded by its task's training paraphrases, or dropped without a task).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from hulc2_app.annotate.rows import Window
from hulc2_app.errors import Hulc2Error
from hulc2_app.policy.config import PolicyConfig
from hulc2_app.record.cache import CacheConfig, CachedRecording, CacheError, build_cache
from hulc2_app.record.features import CAMERAS, open_features
from hulc2_app.sim.env import ROBOT_OBS_NAMES, SCENE_OBS_NAMES
from hulc2_app.tasks.catalog import HELD_OUT_KEYS, TASKS, training_wordings, wording_key  # noqa: F401 (re-exported)


def _angle_columns(names: Sequence[str]) -> np.ndarray:
    return np.array([i for i, n in enumerate(names) if n.rsplit("_", 1)[-1] in ("roll", "pitch", "yaw")])


# An Euler angle jumps by 2 pi where it wraps (the TCP's roll hovers at +-pi: its std over play was 3.1
# rad), so a state input shows each as its sine and cosine, which are continuous.
_ANGLES = {"robot_obs": _angle_columns(ROBOT_OBS_NAMES), "scene_obs": _angle_columns(SCENE_OBS_NAMES)}
STATE_PARTS = tuple((name, size + len(_ANGLES[name])) for name, size in
                    (("robot_obs", len(ROBOT_OBS_NAMES)), ("scene_obs", len(SCENE_OBS_NAMES))))


def state_inputs(name: str, values: np.ndarray) -> np.ndarray:
    """robot_obs or scene_obs (..., n) as a policy reads them (float32): the other columns as they are, then
    the sines, then the cosines of its Euler angles."""
    values = np.asarray(values, np.float32)
    angles = values[..., _ANGLES[name]]
    keep = np.delete(values, _ANGLES[name], axis=-1)
    return np.concatenate([keep, np.sin(angles), np.cos(angles)], axis=-1)


HELD_OUT = HELD_OUT_KEYS  # every task's held-out wordings as wording_key gives them
STD_FLOOR = 0.01  # an input that hardly varies in training (a light never toggled) is not blown up


class PolicyDataError(Hulc2Error, ValueError):
    """The recordings cannot make policy training data; the message says what is missing and what to do."""


class FeatureSource(Protocol):
    """Frozen per-frame image features of cached recordings: what a vision policy trains on."""

    cache_config: CacheConfig  # the cached image sizes the features encode

    def key(self, camera: str) -> str:
        """The encoder key (features.encoder_key) of this camera's features."""
        ...

    def arrays(self, cache: CachedRecording) -> dict[str, np.ndarray]:
        """(frames, D) features of every camera in CAMERAS for this cached recording; CacheError if missing."""
        ...


@dataclass(frozen=True)
class StoredFeatures:
    """A FeatureSource of features built already (features.build_features), by each camera's encoder key."""

    keys: Mapping[str, str]
    cache_config: CacheConfig = CacheConfig()

    def key(self, camera: str) -> str:
        return self.keys[camera]

    def arrays(self, cache: CachedRecording) -> dict[str, np.ndarray]:
        return {camera: open_features(cache, self.keys[camera], camera).array for camera in CAMERAS}


@dataclass(frozen=True)
class Split:
    """One side of the split: play ranges and language windows, as global row numbers of PolicyData.inputs."""

    play: np.ndarray  # (P, 2) int64: [first, end) rows goal windows are drawn from, one range per recording
    first: np.ndarray  # (L,) first row of each language window
    last: np.ndarray  # (L,) last row (inclusive)
    options: np.ndarray  # (L, K) int64 indices into PolicyData.texts a window may be worded by (-1 pads)
    option_count: np.ndarray  # (L,) how many of options[i] are real
    tasks: tuple[str | None, ...]

    def __len__(self) -> int:
        return len(self.first)

    @property
    def play_frames(self) -> int:
        return int((self.play[:, 1] - self.play[:, 0]).sum()) if len(self.play) else 0


@dataclass(frozen=True)
class PolicyData:
    """Inputs and actions of every frame, the texts of every window, and the split."""

    inputs: np.ndarray  # (N, D) float32 (state) or float16 (features)
    actions: np.ndarray  # (N, 7) float32 rel actions taken from each frame
    parts: tuple[tuple[str, int], ...]  # what inputs' columns are, in order: (name, width)
    recording_ids: tuple[str, ...]
    offsets: np.ndarray  # (R + 1,) first row of each recording, then N
    texts: tuple[str, ...]  # every instruction training and validation use (embedded once each)
    train: Split
    val: Split

    def input_stats(self, rows: int = 50_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation (floored) of each input over (up to `rows` of) the training play."""
        ranges = self.train.play
        frames = np.concatenate([np.arange(a, b) for a, b in ranges]) if len(ranges) else np.arange(len(self.inputs))
        if len(frames) > rows:
            frames = np.random.default_rng(seed).choice(frames, rows, replace=False)
        values = self.inputs[np.sort(frames)].astype(np.float64)
        return values.mean(0).astype(np.float32), np.maximum(values.std(0), STD_FLOOR).astype(np.float32)


def input_parts(config: PolicyConfig, feature_dims: Mapping[str, int] | None = None) -> tuple[tuple[str, int], ...]:
    """The per-frame inputs a policy of this config reads, in column order (feature_dims: vision's widths)."""
    if config.obs == "state":
        return STATE_PARTS
    if feature_dims is None:
        raise PolicyDataError("a vision policy needs image features: give it a feature source")
    return tuple((camera, int(feature_dims[camera])) for camera in CAMERAS) + (STATE_PARTS[:1] if config.proprio else ())


def _recording_inputs(cache: CachedRecording, config: PolicyConfig, features: FeatureSource | None,
                      name: str) -> tuple[np.ndarray, dict[str, int] | None]:
    """(frames, D) inputs of one cached recording, and the feature widths (vision)."""
    if config.obs == "state":
        return np.hstack([state_inputs(n, cache[n]) for n, _ in STATE_PARTS]), None
    assert features is not None  # input_parts refuses vision without features first
    try:
        arrays = features.arrays(cache)
    except CacheError as exc:
        raise PolicyDataError(f"{name} has no image features for this policy ({exc}); build the features of every "
                              "recording before training a vision policy") from None
    for camera in CAMERAS:
        if camera not in arrays or len(arrays[camera]) != cache.frames:
            raise PolicyDataError(f"{name}: the feature source gave no {camera} features for each of its "
                                  f"{cache.frames} frames; build its features again")
    columns = [np.asarray(arrays[c], np.float16) for c in CAMERAS]
    if config.proprio:
        columns.append(state_inputs("robot_obs", cache["robot_obs"]).astype(np.float16))
    return np.hstack(columns), {c: arrays[c].shape[1] for c in CAMERAS}


def _wording(window: Window, validation: bool) -> tuple[str, ...]:
    """The texts a window may be worded by: validation, its task's held-out paraphrase; training, any of its
    task's training paraphrases when it was worded by one of them (or, as they never train, a held-out one),
    drawn anew for every sample (windows.language_windows): catalog.training_wordings."""
    task = TASKS.get(window.task or "")
    if validation:
        return (task.eval[0],) if task else (window.text,)
    return training_wordings(window.task, window.text)


def load_data(recordings: Mapping[str, str | Path], windows: Sequence[Window], cache_root: str | Path,
              config: PolicyConfig, val_fraction: float = 0.2, data_fraction: float = 1.0,
              features: FeatureSource | None = None) -> PolicyData:
    """The policy's data from these recordings (recording id -> file) and their language windows: every
    recording cached (built now if missing), its inputs read; PolicyDataError when something is missing.

    data_fraction keeps the first share of each recording's training play and the windows starting in it
    (less play recorded, as the paper's 25% runs)."""
    if not recordings:
        raise PolicyDataError("there are no recordings to train on: record play first (collect or teleoperate)")
    ids = sorted(recordings)
    if not any(w.recording_id in recordings for w in windows):
        raise PolicyDataError("no language annotations on these recordings: annotate some windows first "
                              "(auto-annotation, or the Recordings tab)")
    cache_config = features.cache_config if features is not None and config.obs == "vision" else CacheConfig()
    inputs, actions, offsets, dims = [], [], [0], None
    for rid in ids:
        path = Path(recordings[rid])
        cache = build_cache(path, cache_root, cache_config)
        rows, dims = _recording_inputs(cache, config, features, path.name)
        inputs.append(rows)
        actions.append(np.asarray(cache["rel"], np.float32))
        offsets.append(offsets[-1] + cache.frames)
    parts = input_parts(config, dims)
    by_id = {rid: i for i, rid in enumerate(ids)}
    texts: dict[str, int] = {}
    sides: dict[bool, dict[str, list]] = {v: {"play": [], "first": [], "last": [], "options": [], "tasks": []}
                                         for v in (False, True)}
    for i in range(len(ids)):
        frames = offsets[i + 1] - offsets[i]
        split = int((1 - val_fraction) * frames)
        sides[False]["play"].append((offsets[i], offsets[i] + int(round(data_fraction * split))))
        sides[True]["play"].append((offsets[i] + split, offsets[i] + frames))
    for w in windows:
        if w.recording_id not in by_id:
            continue
        i = by_id[w.recording_id]
        frames = offsets[i + 1] - offsets[i]
        validation = w.start_frame >= (1 - val_fraction) * frames
        wording = _wording(w, validation)
        train_end = sides[False]["play"][i][1] - offsets[i]
        if w.end_frame >= frames or not wording or (not validation and w.start_frame >= train_end):
            continue  # past the cached frames (a stale store), no wording allowed, or outside the kept play
        side = sides[validation]
        side["first"].append(offsets[i] + w.start_frame)
        side["last"].append(offsets[i] + w.end_frame)
        side["options"].append([texts.setdefault(t, len(texts)) for t in wording])
        side["tasks"].append(w.task)
    if not sides[False]["first"] or not sides[True]["first"]:
        raise PolicyDataError(f"need language windows both in the first {100 * (1 - val_fraction):.0f}% of the recordings "
                              f"(training) and in the last {100 * val_fraction:.0f}% (validation); annotate or record more")
    return PolicyData(np.concatenate(inputs), np.concatenate(actions), parts, tuple(ids), np.array(offsets, np.int64),
                      tuple(texts), _split(sides[False]), _split(sides[True]))


def _split(side: dict[str, list]) -> Split:
    width = max(len(o) for o in side["options"])
    options = np.full((len(side["options"]), width), -1, np.int64)
    for row, option in enumerate(side["options"]):
        options[row, :len(option)] = option
    return Split(np.array(side["play"], np.int64).reshape(-1, 2), np.array(side["first"], np.int64),
                 np.array(side["last"], np.int64), options, np.array([len(o) for o in side["options"]], np.int64),
                 tuple(side["tasks"]))
