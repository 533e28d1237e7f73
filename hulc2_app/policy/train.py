"""Training the policy: `hulc2-app train policy`.

Each run writes models/<run>/ (training/run_folder.py): config.json (kind, format version, model and training
settings, seed, sentence encoder, feature keys, data sizes), model.pt (the weights with the lowest validation
NLL), metrics.jsonl (one line per validation) and metrics.json (the kept one). Every step trains on a batch of
language windows and one of goal-image windows over all play (windows.py). Validation runs every
eval_every_steps and at the end on a fixed draw of held-out language windows worded with their tasks' held-out
paraphrases, acting as at inference (the proposed plan, not the recognised one): the action's negative
log-likelihood per frame (val_nll), gripper accuracy and the arm's mean absolute error. Progress goes to the
log as JSON lines (training/events.py); the device, the processes under torchrun, the schedule and the budget
are the training runtime's (hulc2_app/training/).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import TextIO

import numpy as np
import torch

from hulc2_app.annotate.auto import scan
from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.config import FOLDERS
from hulc2_app.language import DEFAULT_MODEL, SentenceEncoder
from hulc2_app.policy.checkpoint import FORMAT_VERSION, KIND
from hulc2_app.policy.config import PolicyConfig, PolicyTrainConfig
from hulc2_app.policy.data import FeatureSource, PolicyData, PolicyDataError, load_data
from hulc2_app.policy.model import PolicyModel
from hulc2_app.policy.windows import WindowBatch, concat, gather, goal_windows, language_windows
from hulc2_app.record.features import CAMERAS
from hulc2_app.training.device import seed_everything
from hulc2_app.training.distributed import Runtime, training_runtime
from hulc2_app.training.events import EventLog
from hulc2_app.training.fit import Validations, set_lr
from hulc2_app.training.run_folder import RunFolder
from hulc2_app.training.schedule import Budget
from hulc2_app.training.settings import ConfigError
from hulc2_app.untrusted import terminal_text

LOSSES = ("loss", "arm_nll", "gripper_loss", "kl", "clip_loss")


def prepare_data(recordings: str | Path, config: PolicyConfig, train_config: PolicyTrainConfig,
                 features: FeatureSource | None = None, log: TextIO | None = None) -> PolicyData:
    """The policy data of a recordings folder: its valid recordings registered with its annotation store and
    cached; files that cannot be read are skipped and named on the log."""
    if not Path(recordings).is_dir():
        raise PolicyDataError(f"there is no recordings folder at {recordings}")
    if config.obs == "vision" and features is None:
        raise PolicyDataError("a vision policy trains on image features: give it their feature source, or train "
                              "on the state")
    store = AnnotationStore(FOLDERS.database_path(recordings))
    valid, skipped = scan(recordings, store)
    for entry in skipped:  # one bad file does not stop training on the others
        print(terminal_text(f"skipped {entry}"), file=log or sys.stderr, flush=True)  # entries name files
    paths = {s.recording_id: s.path for s in valid}
    return load_data(paths, store.windows(), FOLDERS.cache_root(recordings), config, train_config.val_fraction,
                     train_config.data_fraction, features)


def train_policy(recordings: str | Path, out: str | Path, config: PolicyConfig, train_config: PolicyTrainConfig,
                 log: TextIO = sys.stdout, features: FeatureSource | None = None, runtime: Runtime | None = None,
                 language: SentenceEncoder | None = None) -> dict:
    """Train a policy on a recordings folder into the run folder `out`; returns the kept validation (empty on
    ranks other than 0). Without a runtime it joins torchrun's process group when started by torchrun
    (training/distributed.py), else it trains in this process on train_config.device. `language` embeds the
    instructions (default: the packaged sentence encoder)."""
    if runtime is None:
        with training_runtime(train_config.device) as own:
            return train_policy(recordings, out, config, train_config, log, features, own, language)
    check_configs(config, train_config, runtime)
    with runtime.main_first():  # rank 0 builds the caches, the others read them
        data = prepare_data(recordings, config, train_config, features, log if runtime.is_main else None)
    language = language or SentenceEncoder(DEFAULT_MODEL)
    embeddings = language.encode(list(data.texts))
    keys = {c: features.key(c) for c in CAMERAS} if config.obs == "vision" and features is not None else None
    cache = asdict(features.cache_config) if keys else None
    return train(data, embeddings, out, config, train_config, log, runtime,
                 {"language_model": language.name, "features": keys, "cache": cache,
                  "encoders": getattr(features, "sources", None) if keys else None})


def check_configs(config: PolicyConfig, train_config: PolicyTrainConfig, runtime: Runtime) -> None:
    """ConfigError for settings that do not fit together or with the number of processes."""
    if train_config.window_max > config.positions:
        raise ConfigError(f"window max ({train_config.window_max}) must be at most the transformer's positions "
                          f"({config.positions})", "window_max")
    if train_config.language_batch < runtime.world_size:
        raise ConfigError(f"language batch must be at least the number of training processes ({runtime.world_size})",
                          "language_batch")


def _draw(data: PolicyData, c: PolicyTrainConfig, rng: np.random.Generator) -> WindowBatch:
    return concat(language_windows(data.train, c.language_batch, c.window_min, c.window_max, c.language_end_share, rng),
                  goal_windows(data.train, c.goal_batch, c.window_min, c.window_max, rng))


def _tensors(data: PolicyData, batch: WindowBatch, embeddings: np.ndarray, frames: int,
             device: torch.device) -> tuple[torch.Tensor, ...]:
    """(inputs, actions, mask, language, is_language) on the device; goal-image rows get zero language."""
    arrays = gather(data, batch, frames)
    language = np.zeros((len(batch), embeddings.shape[1]), np.float32)
    rows = batch.is_language
    language[rows] = embeddings[batch.text[rows]]
    return tuple(torch.from_numpy(a).to(device) for a in
                 (arrays["inputs"], arrays["actions"], arrays["mask"], language, rows))


def _rows(batch: WindowBatch, language: int, runtime: Runtime) -> WindowBatch:
    """This process's share of a batch: its stride of the language windows and of the goal windows."""
    return concat(batch[:language][runtime.rows()], batch[language:][runtime.rows()])


@torch.no_grad()
def validate(model: PolicyModel, data: PolicyData, windows: WindowBatch, embeddings: np.ndarray, frames: int,
             batch: int = 128) -> dict:
    """Validation figures of held-out language windows, acting as at inference (the model's evaluate())."""
    training = model.training
    model.eval()
    device = model.frames.mean.device
    sums: dict[str, float] = {}
    for start in range(0, len(windows), batch):
        inputs, actions, mask, language, _ = _tensors(data, windows[start:start + batch], embeddings, frames, device)
        for name, value in model.evaluate(inputs, actions, mask, language).items():
            sums[name] = sums.get(name, 0.0) + float(value.sum())
    model.train(training)
    return {"val_nll": sums["nll"] / sums["frames"], "val_gripper_accuracy": sums["gripper_correct"] / sums["frames"],
            "val_arm_error": sums["arm_error"] / sums["frames"]}


def train(data: PolicyData, embeddings: np.ndarray, out: str | Path, config: PolicyConfig,
          train_config: PolicyTrainConfig, log: TextIO = sys.stdout, runtime: Runtime | None = None,
          meta: dict | None = None) -> dict:
    """Train on prepared data (embeddings: one row per data.texts) and keep the model with the lowest val_nll;
    with a minutes budget the run stops, validated, when the next step and validation would end past it.
    `meta` joins config.json. Returns the kept validation (empty on ranks other than 0)."""
    c = train_config
    runtime = runtime or Runtime(torch.device("cpu"))
    check_configs(config, c, runtime)
    if embeddings.shape[1] != config.language_dim:
        raise ConfigError(f"language dim ({config.language_dim}) must be the sentence encoder's output size "
                          f"({embeddings.shape[1]})", "language_dim")
    threads = torch.get_num_threads()
    if c.threads and runtime.device.type == "cpu":
        torch.set_num_threads(c.threads)
    try:
        return _train(data, embeddings, out, config, c, log, runtime, meta or {})
    finally:
        torch.set_num_threads(threads)


def _train(data: PolicyData, embeddings: np.ndarray, out: str | Path, config: PolicyConfig, c: PolicyTrainConfig,
           log: TextIO, runtime: Runtime, meta: dict) -> dict:
    config = replace(config, input_parts=data.parts)
    seed_everything(c.seed)
    rng = np.random.default_rng(c.seed)  # rank 0's draws are every rank's (Runtime.shared)
    model = PolicyModel(config)
    model.set_normaliser(*data.input_stats(seed=c.seed))
    step_model = runtime.wrap(model)
    optimiser = torch.optim.Adam(model.parameters(), lr=c.lr)
    val_windows = language_windows(data.val, c.val_windows, c.window_min, c.window_max, c.language_end_share,
                                   np.random.default_rng(c.seed + 1))
    run = RunFolder(out) if runtime.is_main else None
    events = EventLog(log if runtime.is_main else None)
    if run is not None:
        run.write_config({"format_version": FORMAT_VERSION, "kind": KIND, **meta, "model": config.to_dict(),
                          "train": asdict(c), "train_windows": len(data.train), "val_windows": len(data.val),
                          "play_frames": data.train.play_frames, "device": str(runtime.device),
                          "processes": runtime.world_size})
    steps_per_epoch = max(1, math.ceil(data.train.play_frames / (c.goal_batch or c.language_batch)))
    total = c.epochs * steps_per_epoch
    budget = Budget(total, c.minutes)
    validations = Validations(run, events, budget, model, "val_nll")
    losses: list[float] = []
    try:
        for step in range(1, total + 1):
            started = time.perf_counter()
            lr = set_lr(optimiser, c.lr, c.lr_floor, budget.progress(step - 1))
            batch = _rows(WindowBatch.from_array(runtime.shared(_draw(data, c, rng).to_array())), c.language_batch,
                          runtime)
            parts = step_model(*_tensors(data, batch, embeddings, c.window_max, runtime.device))
            optimiser.zero_grad()
            parts["loss"].backward()
            if c.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), c.grad_clip)
            optimiser.step()
            values = {name: float(parts[name].detach()) for name in LOSSES}
            losses.append(values["loss"])
            epoch = (step - 1) // steps_per_epoch + 1
            events.step(step, total, epoch, budget.progress(step), budget.elapsed_s, **values, lr=lr)
            over = validations.would_overrun(runtime, time.perf_counter() - started)
            if not (step % c.eval_every_steps == 0 or step == total or over):
                continue
            validations({"epoch": epoch, "step": step, "train_loss": float(np.mean(losses))},
                        lambda: validate(model, data, val_windows, embeddings, c.window_max))
            losses = []
            if over:
                break
    finally:
        if run is not None:
            run.close()
    return run.best if run is not None else {}  # ranks other than 0 keep no run folder
