"""The affordance model's commands: train, evaluate and predict."""

from __future__ import annotations

import argparse
import os
import sys
import time

from hulc2_app.affordance.config import AffordanceConfig, TrainConfig, training_config
from hulc2_app.cli.common import AddCommand, UsageError, open_env, open_store, say
from hulc2_app.config import DATA, FOLDERS
from hulc2_app.training.events import EventLog
from hulc2_app.training.settings import ConfigError, add_arguments, on_command_line, values_from

SILENT = EventLog(None)  # where no one reads the phases (evaluation, a run without --json)


def _affordance_data(recordings: str, size: int, val_fraction: float, data_fraction: float, seed: int,
                     horizon: int = DATA.label_horizon, events: EventLog = SILENT):
    """Labels extracted from the annotated recordings, split and cached at the model's image size (each stage a
    phase line for the Train tab)."""
    from hulc2_app.affordance.dataset import load_data
    from hulc2_app.annotate.auto import scan
    from hulc2_app.annotate.labels import extract_all

    if not os.path.isdir(recordings):
        raise UsageError(f"no recordings folder at {recordings}")
    store = open_store(recordings)
    skipped = scan(recordings, store)[1]
    events.phase("extracting the labels")
    labels = extract_all(recordings, store, horizon)
    for entry in skipped + labels.skipped:  # one bad file does not stop training on the others
        say(f"skipped {entry}", file=sys.stderr)
    events.phase("caching the labelled frames")
    try:
        data = load_data(labels, store, FOLDERS.cache_root(recordings), size,
                         val_fraction=val_fraction, data_fraction=data_fraction, seed=seed)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return data, store


def _arm_away(data, store, recordings: str, seed: int, quiet: bool, events: EventLog = SILENT):
    """The training samples' arm-away renders (made now unless kept from an earlier run), with a progress bar and
    a phase line every 2% of them."""
    from tqdm import tqdm

    from hulc2_app.affordance.arm_away import build_arm_away

    paths = {rid: row["path"] for rid, row in store.recordings().items()}
    t = data.train
    with tqdm(desc="arm-away renders", unit="frame", file=sys.stderr, disable=quiet) as bar:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)
            if done == 1 or done == total or done % max(1, total // 50) == 0:
                events.phase("rendering the arm-away frames", done / total)

        return build_arm_away(data.recording_ids, paths, t.recording, t.frame, t.world, data.image_size,
                              FOLDERS.cache_root(recordings), seed, progress)


def _train(args: argparse.Namespace) -> dict | None:
    try:  # before torch loads: a bad number is refused at once
        config = training_config(values_from(args, TrainConfig, AffordanceConfig))
    except ConfigError as exc:
        raise UsageError(on_command_line(exc, TrainConfig, AffordanceConfig)) from None
    if config.image_encoder == "frozen" and not args.init:
        raise UsageError("--image-encoder frozen needs --init RUN: the run whose encoder to keep")
    if args.init:
        from hulc2_app.affordance.runs import read_config

        read_config(args.init)  # CheckpointError before the labels are extracted: not a run this version reads
    from hulc2_app.affordance.train import texts_to_embed, train  # torch: seconds, so after the checks
    from hulc2_app.language import DEFAULT_MODEL, SentenceEncoder
    from hulc2_app.training.distributed import training_runtime

    # under torchrun every process runs this; without it, one process on config.device
    out = args.out or os.path.join(FOLDERS.models, f"affordance-{time.strftime('%Y%m%d-%H%M%S')}")
    with training_runtime(config.device) as runtime:
        events = EventLog(sys.stderr if args.json and runtime.is_main else None)  # what the Train tab reads
        with runtime.main_first():  # rank 0 extracts the labels and builds the caches, the others read them
            data, store = _affordance_data(args.recordings, config.model.image_size, config.val_fraction,
                                           config.data_fraction, config.seed, config.label_horizon, events)
            if config.arm_away > 0:
                data.arm_away = _arm_away(data, store, args.recordings, config.seed, args.quiet or not runtime.is_main,
                                          events)
        events.phase("embedding the instructions")
        texts = texts_to_embed(data)
        embeddings = dict(zip(texts, SentenceEncoder(DEFAULT_MODEL).encode(texts), strict=True))
        best = train(data, embeddings, out, config, DEFAULT_MODEL, log=sys.stderr if args.json else sys.stdout,
                     runtime=runtime, init=args.init)
    if not runtime.is_main:
        return None  # rank 0 reports the run
    return {"checkpoint": out, "train_samples": len(data.train), "val_samples": len(data.val), "best": best}


RECORDING_OPTIONS = ("--recordings", "--unseen", "--no-language")  # validation on recordings
CHAIN_OPTIONS = ("--seed", "--paraphrases")  # with --chains: chain start states


def _evaluate(args: argparse.Namespace) -> dict:
    """On recordings (validation errors, language check), or with --chains on chain start states."""
    given = {"--recordings": args.recordings is not None, "--unseen": args.unseen, "--no-language": args.no_language,
             "--seed": args.seed is not None, "--paraphrases": args.paraphrases is not None}
    if args.chains is not None:
        mixed = [o for o in RECORDING_OPTIONS if given[o]]
        if mixed:
            raise UsageError(f"{', '.join(mixed)} measure on recordings and --chains on chain start states; give one "
                             "or the other")
        return _evaluate_chains(args)
    missing = [o for o in CHAIN_OPTIONS if given[o]]
    if missing:
        raise UsageError(f"{', '.join(missing)} only apply with --chains N (the chain-state evaluation)")
    from hulc2_app.affordance.evaluate import language_check, validation_errors

    predictor = _predictor(args)
    meta = predictor.meta
    val_fraction = 1.0 if args.unseen else meta["train"]["val_fraction"]
    data, store = _affordance_data(args.recordings or FOLDERS.recordings, meta["model"]["image_size"], val_fraction,
                                   1.0, meta["train"]["seed"])
    result = {"checkpoint": args.checkpoint, "val_samples": len(data.val), **validation_errors(predictor, data)}
    if not args.no_language:
        recordings = {r: row["path"] for r, row in store.recordings().items()}
        result["language"] = language_check(predictor, recordings, data, open_env(render=False))
    return result


def _predictor(args: argparse.Namespace):
    """The checkpoint's predictor; with --encoder, a checkpoint trained with another sentence encoder is refused."""
    from hulc2_app.affordance.predict import AffordancePredictor
    from hulc2_app.affordance.runs import read_config

    if args.encoder is not None:
        trained = read_config(args.checkpoint).get("language_model")  # CheckpointError: a bad folder
        if trained != args.encoder:
            raise UsageError(f"{args.checkpoint} was trained with the sentence encoder {trained!r}, not {args.encoder!r}")
    return AffordancePredictor(args.checkpoint)


def _evaluate_chains(args: argparse.Namespace) -> dict:
    from tqdm import tqdm

    from hulc2_app.evaluate.affordance_chains import check_chain_count, measure_chains
    from hulc2_app.evaluate.paraphrases import read_paraphrases

    check_chain_count(args.chains)  # the bad input first: loading the models takes seconds
    paraphrases = read_paraphrases(args.paraphrases) if args.paraphrases else None
    predictor = _predictor(args)
    env = open_env(render=True)
    try:
        with tqdm(total=args.chains, desc="chains", unit="chain", file=sys.stderr, disable=args.quiet) as bar:
            result = measure_chains(predictor, env, args.chains, 0 if args.seed is None else args.seed, paraphrases,
                                    progress=lambda _: bar.update())
    finally:
        env.close()
    return result.to_dict()


def _predict(args: argparse.Namespace) -> dict:
    from hulc2_app.affordance.predict import AffordancePredictor
    from hulc2_app.annotate.labels import static_calibration
    from hulc2_app.language import clean_instruction
    from hulc2_app.record.reader import Recording
    from hulc2_app.record.recorder import RecordingError
    from hulc2_app.training.checkpoint import CheckpointError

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
    p.add_argument("--init", metavar="RUN", help="start from this run's weights where they fit the model (a new "
                                                  "depth head starts fresh); with --image-encoder frozen, its encoder")
    add_arguments(p, TrainConfig, AffordanceConfig)  # the settings' flags, defaults and help (affordance/config.py)
    p = add("evaluate", "an affordance model's validation errors and language check on recordings, or with "
                        "--chains its errors from the start states of seeded chains", _evaluate, kind="affordance")
    p.add_argument("--checkpoint", required=True, help="run folder from `train affordance`")
    p.add_argument("--recordings", help=f"its recordings (--unseen: others; default {FOLDERS.recordings})")
    p.add_argument("--no-language", action="store_true", help="skip the red/blue block language check")
    p.add_argument("--unseen", action="store_true",
                   help="the recordings were never trained on (another collection): measure on all their frames")
    p.add_argument("--chains", type=int, metavar="N",
                   help="instead of recordings: N seeded chains run by the scripted expert; at each subtask's start "
                        "the prediction against the expert's interaction point, per task and family")
    p.add_argument("--seed", type=int, help="with --chains: chooses the chains (default 0)")
    p.add_argument("--paraphrases", help="with --chains: JSON object task name -> list of instructions, one drawn "
                                         "per subtask (default: each task's held-out wording)")
    p.add_argument("--encoder", help="refuse a checkpoint trained with another sentence encoder than this one")
    p = add("predict", "run an affordance model on a recorded frame", _predict, kind="affordance")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--recording", required=True)
    p.add_argument("--frame", type=int, required=True)
    p.add_argument("--text", required=True)
