"""The affordance model's commands: train, evaluate and predict."""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

from hulc2_app.affordance.config import DEPTH_HEADS, AffordanceConfig, TrainConfig, decoder_channels_for
from hulc2_app.cli.common import AddCommand, UsageError, open_env, open_store, store_errors_as_usage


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
        print(f"skipped {entry}", file=sys.stderr)
    try:
        data = load_data(labels, store, os.path.join(recordings, ".cache"), size,
                         val_fraction=val_fraction, data_fraction=data_fraction, seed=seed)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return data, store


@store_errors_as_usage
def _train(args: argparse.Namespace) -> dict:
    if not 0 < args.data_fraction <= 1:
        raise UsageError("--data-fraction must be in (0, 1]")
    if args.epochs < 1 or (args.minutes is not None and not 0 < args.minutes < math.inf):  # NaN too
        raise UsageError("--epochs must be at least 1 and --minutes a positive, finite number")
    if args.size % 32 or not 32 <= args.size <= 512:
        raise UsageError("--size must be a multiple of 32 between 32 and 512")
    if not 4 <= args.width <= 128 or args.batch < 1:
        raise UsageError("--width must be in 4..128 and --batch at least 1")
    if not 0 < args.val_fraction < 1:
        raise UsageError("--val-fraction must be in (0, 1)")
    if args.seed < 0:
        raise UsageError("--seed must be >= 0")
    model = AffordanceConfig(image_size=args.size, width=args.width, depth_head=args.depth_head,
                             decoder_channels=decoder_channels_for(args.width))
    config = TrainConfig(epochs=args.epochs, minutes=args.minutes, batch_size=args.batch, data_fraction=args.data_fraction,
                         val_fraction=args.val_fraction, seed=args.seed, model=model,
                         counterfactual_weight=args.counterfactual_weight, colour_swap=args.colour_swap)
    if not 0 <= config.counterfactual_weight < math.inf:  # NaN too
        raise UsageError("--counterfactual-weight must be a finite number >= 0")
    if not 0 <= config.colour_swap <= 1:
        raise UsageError("--colour-swap must be in [0, 1]")
    from hulc2_app.affordance.train import texts_to_embed, train  # torch: seconds, so after the checks
    from hulc2_app.language import DEFAULT_MODEL, SentenceEncoder

    data, _ = _affordance_data(args.recordings, args.size, args.val_fraction, args.data_fraction, args.seed)
    texts = texts_to_embed(data)
    embeddings = dict(zip(texts, SentenceEncoder(DEFAULT_MODEL).encode(texts), strict=True))
    out = args.out or os.path.join("models", f"affordance-{time.strftime('%Y%m%d-%H%M%S')}")
    best = train(data, embeddings, out, config, DEFAULT_MODEL, log=sys.stderr if args.json else sys.stdout)
    return {"checkpoint": out, "train_samples": len(data.train), "val_samples": len(data.val), "best": best}


@store_errors_as_usage
def _evaluate(args: argparse.Namespace) -> dict:
    from hulc2_app.affordance.evaluate import language_check, validation_errors
    from hulc2_app.affordance.predict import AffordancePredictor, CheckpointError

    try:
        predictor = AffordancePredictor(args.checkpoint)
    except CheckpointError as exc:
        raise UsageError(str(exc)) from None
    meta = predictor.meta
    data, store = _affordance_data(args.recordings, meta["model"]["image_size"], meta["train"]["val_fraction"],
                                   1.0, meta["train"]["seed"])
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
    p = add("train", "train a model from the recordings (affordance)", _train)
    p.add_argument("what", choices=("affordance",))
    p.add_argument("--recordings", default="recordings")
    p.add_argument("--out", help="run folder (default: models/affordance-<time>)")
    p.add_argument("--epochs", type=int, default=TrainConfig.epochs)
    p.add_argument("--minutes", type=float, help="wall-clock budget: no epoch starts that would end past it")
    p.add_argument("--data-fraction", type=float, default=TrainConfig.data_fraction,
                   help="share of training windows to use")
    p.add_argument("--val-fraction", type=float, default=TrainConfig.val_fraction,
                   help="windows starting in this last share of each recording validate")
    p.add_argument("--size", type=int, default=AffordanceConfig.image_size, help="input image size (multiple of 32)")
    p.add_argument("--width", type=int, default=AffordanceConfig.width, help="channels of the first encoder stage")
    p.add_argument("--batch", type=int, default=TrainConfig.batch_size)
    p.add_argument("--seed", type=int, default=TrainConfig.seed)
    p.add_argument("--depth-head", choices=DEPTH_HEADS, default=AffordanceConfig.depth_head,
                   help="pixel: the depth is learnt as a function of the object's pixel (the camera is fixed); "
                        "reference: an MLP on the bottleneck and the language (the HULC++ paper's)")
    p.add_argument("--counterfactual-weight", type=float, default=TrainConfig.counterfactual_weight,
                   help="weight of the counterfactual-instruction loss (0: off)")
    p.add_argument("--colour-swap", type=float, default=TrainConfig.colour_swap,
                   help="share of training samples shown with red and blue exchanged, image and words (0: off)")
    p = add("evaluate", "a trained model's validation errors and language check (affordance)", _evaluate)
    p.add_argument("what", choices=("affordance",))
    p.add_argument("--checkpoint", required=True, help="run folder from `train affordance`")
    p.add_argument("--recordings", default="recordings", help="the recordings it was trained on")
    p.add_argument("--no-language", action="store_true", help="skip the red/blue block language check")
    p = add("predict", "run a trained model on a recorded frame (affordance)", _predict)
    p.add_argument("what", choices=("affordance",))
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--recording", required=True)
    p.add_argument("--frame", type=int, required=True)
    p.add_argument("--text", required=True)
