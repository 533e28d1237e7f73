"""The affordance model's commands: train, evaluate and predict."""

from __future__ import annotations

import argparse
import os
import sys
import time

from hulc2_app.affordance.config import AffordanceConfig, TrainConfig, training_config
from hulc2_app.cli.common import AddCommand, UsageError, open_env, open_store, say
from hulc2_app.config import FOLDERS
from hulc2_app.training.settings import ConfigError, add_arguments, on_command_line, values_from


def _affordance_data(recordings: str, size: int, val_fraction: float, data_fraction: float, seed: int):
    """Labels extracted from the annotated recordings, split and cached at the model's image size."""
    from hulc2_app.affordance.dataset import load_data
    from hulc2_app.annotate.auto import scan
    from hulc2_app.annotate.labels import extract_all

    if not os.path.isdir(recordings):
        raise UsageError(f"no recordings folder at {recordings}")
    store = open_store(recordings)
    skipped = scan(recordings, store)[1]
    labels = extract_all(recordings, store)
    for entry in skipped + labels.skipped:  # one bad file does not stop training on the others
        say(f"skipped {entry}", file=sys.stderr)
    try:
        data = load_data(labels, store, FOLDERS.cache_root(recordings), size,
                         val_fraction=val_fraction, data_fraction=data_fraction, seed=seed)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return data, store


def _train(args: argparse.Namespace) -> dict | None:
    try:  # before torch loads: a bad number is refused at once
        config = training_config(values_from(args, TrainConfig, AffordanceConfig))
    except ConfigError as exc:
        raise UsageError(on_command_line(exc, TrainConfig, AffordanceConfig)) from None
    from hulc2_app.affordance.train import texts_to_embed, train  # torch: seconds, so after the checks
    from hulc2_app.language import DEFAULT_MODEL, SentenceEncoder
    from hulc2_app.training.distributed import training_runtime

    # under torchrun every process runs this; without it, one process on config.device
    out = args.out or os.path.join(FOLDERS.models, f"affordance-{time.strftime('%Y%m%d-%H%M%S')}")
    with training_runtime(config.device) as runtime:
        with runtime.main_first():  # rank 0 extracts the labels and builds the caches, the others read them
            data, _ = _affordance_data(args.recordings, config.model.image_size, config.val_fraction,
                                       config.data_fraction, config.seed)
        texts = texts_to_embed(data)
        embeddings = dict(zip(texts, SentenceEncoder(DEFAULT_MODEL).encode(texts), strict=True))
        best = train(data, embeddings, out, config, DEFAULT_MODEL, log=sys.stderr if args.json else sys.stdout,
                     runtime=runtime)
    if not runtime.is_main:
        return None  # rank 0 reports the run
    return {"checkpoint": out, "train_samples": len(data.train), "val_samples": len(data.val), "best": best}


def _evaluate(args: argparse.Namespace) -> dict:
    from hulc2_app.affordance.evaluate import language_check, validation_errors
    from hulc2_app.affordance.predict import AffordancePredictor

    predictor = AffordancePredictor(args.checkpoint)
    meta = predictor.meta
    val_fraction = 1.0 if args.unseen else meta["train"]["val_fraction"]
    data, store = _affordance_data(args.recordings, meta["model"]["image_size"], val_fraction, 1.0,
                                   meta["train"]["seed"])
    result = {"checkpoint": args.checkpoint, "val_samples": len(data.val), **validation_errors(predictor, data)}
    if not args.no_language:
        recordings = {r: row["path"] for r, row in store.recordings().items()}
        result["language"] = language_check(predictor, recordings, data, open_env(render=False))
    return result


def _predict(args: argparse.Namespace) -> dict:
    from hulc2_app.affordance.predict import AffordancePredictor, CheckpointError
    from hulc2_app.annotate.labels import static_calibration
    from hulc2_app.language import clean_instruction
    from hulc2_app.record.reader import Recording
    from hulc2_app.record.recorder import RecordingError

    try:
        text = clean_instruction(args.text)  # before loading anything
    except ValueError as exc:
        raise UsageError(f"--text: {exc}") from None
    try:
        predictor = AffordancePredictor(args.checkpoint)
        with Recording(args.recording) as recording:
            frame = recording.frame(args.frame)
            calibration = static_calibration(recording)
        prediction = predictor.predict(frame["rgb_static"], text, calibration)
    except (CheckpointError, RecordingError, IndexError, ValueError, FileNotFoundError) as exc:
        raise UsageError(str(exc)) from None
    return {"frame": args.frame, "text": text, **prediction.to_dict()}


def add_commands(add: AddCommand) -> None:
    """Register this group's commands and their arguments."""
    p = add("train", "train the affordance model from the recordings", _train, kind="affordance")
    p.add_argument("--recordings", default=FOLDERS.recordings)
    p.add_argument("--out", help="run folder (default: models/affordance-<time>)")
    add_arguments(p, TrainConfig, AffordanceConfig)  # the settings' flags, defaults and help (affordance/config.py)
    p = add("evaluate", "an affordance model's validation errors and language check", _evaluate, kind="affordance")
    p.add_argument("--checkpoint", required=True, help="run folder from `train affordance`")
    p.add_argument("--recordings", default=FOLDERS.recordings, help="its recordings (--unseen: others)")
    p.add_argument("--no-language", action="store_true", help="skip the red/blue block language check")
    p.add_argument("--unseen", action="store_true",
                   help="the recordings were never trained on (another collection): measure on all their frames")
    p = add("predict", "run an affordance model on a recorded frame", _predict, kind="affordance")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--recording", required=True)
    p.add_argument("--frame", type=int, required=True)
    p.add_argument("--text", required=True)
