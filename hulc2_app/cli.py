"""`hulc2-app` sub-commands. `serve` (the default) starts the browser app; the rest run headless."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence

# Offscreen rendering through EGL (Mesa on a CPU) unless the user chose another backend.
os.environ.setdefault("MUJOCO_GL", "egl")


class UsageError(Exception):
    """Bad command-line input; printed without a traceback."""


def _tasks(args: argparse.Namespace) -> dict:
    from hulc2_app.tasks.catalog import CATALOG

    return {"tasks": [t.to_dict() for t in CATALOG], "count": len(CATALOG)}


def _select_tasks(spec: str | None):
    from hulc2_app.tasks.catalog import CATALOG, get_task

    if not spec:
        return CATALOG
    try:
        return tuple(get_task(name.strip()) for name in spec.split(",") if name.strip())
    except KeyError as exc:
        raise UsageError(exc.args[0]) from None


def _env(render: bool):
    from hulc2_app.config import SimConfig
    from hulc2_app.sim.env import PlayTableEnv

    return PlayTableEnv(SimConfig(render=render))


def _expert(args: argparse.Namespace) -> dict:
    from tqdm import tqdm

    from hulc2_app.tasks.expert import evaluate_expert

    if args.trials < 1:
        raise UsageError("--trials must be at least 1")
    tasks = _select_tasks(args.tasks)
    env = _env(render=False)
    with tqdm(total=len(tasks) * args.trials, desc="expert", unit="run", file=sys.stderr, disable=args.quiet) as bar:
        results = evaluate_expert(env, args.trials, args.seed, tasks, progress=lambda _: bar.update())
    per_task = {
        name: {"success": sum(r.success for r in runs), "trials": len(runs),
               "rate": sum(r.success for r in runs) / len(runs),
               "errors": sorted({r.error for r in runs if r.error})}
        for name, runs in results.items()
    }
    total = sum(v["success"] for v in per_task.values())
    trials = sum(v["trials"] for v in per_task.values())
    return {"seed": args.seed, "trials_per_task": args.trials, "tasks": per_task,
            "overall_rate": total / trials, "successes": total, "runs": trials}


def _chains(args: argparse.Namespace) -> dict:
    from tqdm import tqdm

    from hulc2_app.tasks.chains import run_chains, sample_chains, success_rates

    if args.count < 1:
        raise UsageError("--count must be at least 1")
    chains = sample_chains(args.count, args.seed)
    out: dict = {"seed": args.seed, "count": len(chains), "chains": [c.tasks for c in chains]}
    if args.run:
        env = _env(render=False)
        with tqdm(total=len(chains), desc="chains", unit="chain", file=sys.stderr, disable=args.quiet) as bar:
            results = run_chains(env, chains, progress=lambda _: bar.update())
        rates, avg = success_rates(results)
        out.update(success_rate={str(k + 1): r for k, r in enumerate(rates)}, average_length=avg,
                   completed=[r.completed for r in results])
    return out


def _play(args: argparse.Namespace) -> dict:
    from hulc2_app.tasks.play import scripted_play

    if args.steps < 1:
        raise UsageError("--steps must be at least 1")
    env = _env(render=not args.no_render)
    report = scripted_play(env, args.steps, args.seed)
    out = report.to_dict(env.config.control_hz)
    if not args.events:
        out.pop("events")
    out["rendering"] = not args.no_render
    return out


def _collect(args: argparse.Namespace) -> dict:
    from hulc2_app.record.collect import collect

    if args.minutes <= 0:
        raise UsageError("--minutes must be positive")
    if args.workers < 1:
        raise UsageError("--workers must be at least 1")
    report = collect(args.minutes, args.workers, args.out, args.seed, show_progress=not args.quiet)
    from hulc2_app.config import SimConfig

    return report.to_dict(SimConfig().control_hz)


def _info(args: argparse.Namespace) -> dict:
    from hulc2_app.record.reader import inspect

    if not os.path.exists(args.path):
        raise UsageError(f"{args.path} does not exist")
    return inspect(args.path, verify=True).to_dict()


def _recover(args: argparse.Namespace) -> dict:
    from hulc2_app.record.recorder import RecordingError
    from hulc2_app.record.recovery import recover, recover_all

    try:
        results = recover_all(args.path) if os.path.isdir(args.path) else [recover(args.path)]
    except RecordingError as exc:
        raise UsageError(str(exc)) from None
    return {"recovered": [r.__dict__ for r in results]}


def _store(recordings: str):
    from hulc2_app.annotate.store import AnnotationStore

    return AnnotationStore(os.path.join(recordings, "annotations.sqlite3"))


def _annotate(args: argparse.Namespace) -> dict:
    from hulc2_app.annotate.auto import auto_annotate, scan

    if not os.path.isdir(args.recordings):
        raise UsageError(f"no recordings folder at {args.recordings}")
    store = _store(args.recordings)
    if args.action == "auto":
        try:
            return auto_annotate(args.recordings, store, fraction=args.fraction, seed=args.seed).to_dict()
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    scan(args.recordings, store)
    if args.action == "stats":
        return store.coverage()
    if not args.out:
        raise UsageError("annotate export needs --out PATH")
    path = store.export_calvin(args.out) if args.format == "calvin" else store.export_json(args.out)
    return {"exported": str(path), "windows": len(store.windows())}


def _cache(args: argparse.Namespace) -> dict:
    from tqdm import tqdm

    from hulc2_app.record.cache import CacheConfig, build_cache
    from hulc2_app.record.recorder import RecordingError
    from hulc2_app.record.schemas import FINAL_SUFFIX

    paths = sorted(p for p in os.listdir(args.recordings) if p.endswith(FINAL_SUFFIX))
    config = CacheConfig(args.static_size, args.gripper_size)
    built, skipped = [], []
    for name in tqdm(paths, desc="cache", unit="recording", file=sys.stderr, disable=args.quiet):
        try:
            cached = build_cache(os.path.join(args.recordings, name), os.path.join(args.recordings, ".cache"), config)
            built.append({"recording": name, "frames": cached.frames, "folder": str(cached.folder)})
        except RecordingError as exc:
            skipped.append({"recording": name, "problem": str(exc)})
    return {"built": built, "skipped": skipped}


def _labels(args: argparse.Namespace) -> dict:
    from hulc2_app.annotate.auto import scan
    from hulc2_app.annotate.labels import extract_all

    if not os.path.isdir(args.recordings):
        raise UsageError(f"no recordings folder at {args.recordings}")
    if args.horizon < 1:
        raise UsageError("--horizon must be at least 1 frame")
    store = _store(args.recordings)
    scan(args.recordings, store)
    labels = extract_all(args.recordings, store, args.horizon)
    out = args.out or os.path.join(args.recordings, "affordance_labels.npz")
    labels.save(out)
    return {"saved": out, **labels.stats()}


def _affordance_data(recordings: str, size: int, val_fraction: float, data_fraction: float, seed: int):
    """Labels extracted from the annotated recordings, split and cached at the model's image size."""
    from hulc2_app.affordance.dataset import load_data
    from hulc2_app.annotate.auto import scan
    from hulc2_app.annotate.labels import extract_all

    if not os.path.isdir(recordings):
        raise UsageError(f"no recordings folder at {recordings}")
    store = _store(recordings)
    scan(recordings, store)
    labels = extract_all(recordings, store)
    try:
        data = load_data(labels, store, os.path.join(recordings, ".cache"), size,
                         val_fraction=val_fraction, data_fraction=data_fraction, seed=seed)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return data, store


def _train(args: argparse.Namespace) -> dict:
    import time

    from hulc2_app.affordance.model import AffordanceConfig
    from hulc2_app.affordance.train import TrainConfig, texts_to_embed, train
    from hulc2_app.language import DEFAULT_MODEL, SentenceEncoder

    if not 0 < args.data_fraction <= 1:
        raise UsageError("--data-fraction must be in (0, 1]")
    if args.epochs < 1 or (args.minutes is not None and args.minutes <= 0):
        raise UsageError("--epochs must be at least 1 and --minutes positive")
    if args.counterfactual_weight < 0:
        raise UsageError("--counterfactual-weight must not be negative")
    if args.size % 32 or not 32 <= args.size <= 512:
        raise UsageError("--size must be a multiple of 32 between 32 and 512")
    if not 4 <= args.width <= 128 or args.batch < 1:
        raise UsageError("--width must be in 4..128 and --batch at least 1")
    if not 0 < args.val_fraction < 1:
        raise UsageError("--val-fraction must be in (0, 1)")
    model = AffordanceConfig(image_size=args.size, width=args.width,
                             decoder_channels=tuple(args.width * k for k in (8, 4, 2, 1)) + (max(args.width // 2, 4),))
    config = TrainConfig(epochs=args.epochs, minutes=args.minutes, batch_size=args.batch, data_fraction=args.data_fraction,
                         val_fraction=args.val_fraction, seed=args.seed, model=model,
                         counterfactual_weight=args.counterfactual_weight)
    data, _ = _affordance_data(args.recordings, args.size, args.val_fraction, args.data_fraction, args.seed)
    texts = texts_to_embed(data)
    embeddings = dict(zip(texts, SentenceEncoder(DEFAULT_MODEL).encode(texts), strict=True))
    out = args.out or os.path.join("models", f"affordance-{time.strftime('%Y%m%d-%H%M%S')}")
    best = train(data, embeddings, out, config, DEFAULT_MODEL, log=sys.stderr if args.json else sys.stdout)
    return {"checkpoint": out, "train_samples": len(data.train), "val_samples": len(data.val), "best": best}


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
        result["language"] = language_check(predictor, recordings, data, _env(render=False))
    return result


def _predict(args: argparse.Namespace) -> dict:
    from hulc2_app.affordance.predict import AffordancePredictor, CheckpointError
    from hulc2_app.annotate.labels import static_calibration
    from hulc2_app.record.reader import Recording
    from hulc2_app.record.recorder import RecordingError

    try:
        predictor = AffordancePredictor(args.checkpoint)
        with Recording(args.recording) as recording:
            frame = recording.frame(args.frame)
            calibration = static_calibration(recording)
        prediction = predictor.predict(frame["rgb_static"], args.text, calibration)
    except (CheckpointError, RecordingError, IndexError, ValueError, FileNotFoundError) as exc:
        raise UsageError(str(exc)) from None
    return {"frame": args.frame, "text": args.text, **prediction.to_dict()}


def _serve(args: argparse.Namespace) -> dict | None:
    import ipaddress
    import socket
    import webbrowser

    try:
        loopback = ipaddress.ip_address(socket.gethostbyname(args.host)).is_loopback
    except (OSError, ValueError):
        raise UsageError(f"cannot resolve --host {args.host}") from None
    if not loopback and not args.allow_remote:
        raise UsageError(f"--host {args.host} listens beyond this machine; add --allow-remote if that is intended")
    from hulc2_app.ui.app import App, ServeConfig

    try:
        app = App(ServeConfig(args.host, args.port, args.recordings, args.models))
    except OSError as exc:
        raise UsageError(f"cannot listen on {args.host}:{args.port} ({exc}); pick another --port") from None
    for result in app.controller.recovered:
        kept = f"{result.frames} frames kept in {result.recovered}" if result.recovered else "nothing was complete"
        print(f"recovered unfinished recording {result.original}: {kept} (original in {result.kept_original})",
              file=sys.stderr)
    print(f"hulc2-app is running at {app.url}  (Ctrl+C to stop)", flush=True)
    if not args.headless:
        webbrowser.open(app.url)
    try:
        app.wait()
    finally:
        app.close()
    return None


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hulc2-app", description=__doc__)
    sub = parser.add_subparsers(dest="command")

    def add(name: str, help_text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--json", action="store_true", help="print the result as JSON")
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        return p

    p = add("serve", "start the browser app (default)")
    p.add_argument("--recordings", default="recordings", help="recordings folder (unfinished ones are recovered)")
    p.add_argument("--models", default="models", help="training runs folder (the Train and Affordance tabs)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--allow-remote", action="store_true", help="allow a --host that is not a loopback address")
    p.add_argument("--headless", action="store_true", help="do not open a browser (servers, tests)")
    add("tasks", "list the task catalog with its language templates")
    p = add("expert", "run each task's scripted expert from seeded valid start states")
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tasks", help="comma-separated task names (default: all)")
    p = add("chains", "sample CALVIN-style 5-task chains; --run executes them with the scripted expert")
    p.add_argument("--count", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--run", action="store_true")
    p = add("play", "scripted reset-free play, headless")
    p.add_argument("--steps", type=int, default=9000, help="15 Hz control steps (9000 = 10 minutes)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-render", action="store_true", help="skip the camera images (physics only)")
    p.add_argument("--events", action="store_true", help="include every task event in the output")
    p = add("collect", "scripted play recorded to MCAP by parallel workers (one file per worker)")
    p.add_argument("--minutes", type=float, default=10.0, help="simulated minutes in total")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default="recordings")
    p.add_argument("--seed", type=int, default=0)
    p = add("info", "summary of a recording (frames, duration, channels, damaged or not)")
    p.add_argument("path")
    p = add("recover", "recover an unfinished or damaged recording (or every unfinished one in a folder)")
    p.add_argument("path")
    p = add("annotate", "language annotations: auto-annotate, coverage statistics, export")
    p.add_argument("action", choices=("auto", "stats", "export"))
    p.add_argument("--recordings", default="recordings")
    p.add_argument("--fraction", type=float, default=0.01, help="annotated windows per frame (CALVIN: 0.01)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--format", choices=("calvin", "json"), default="calvin")
    p.add_argument("--out", help="export file (.npy for calvin, .json for json)")
    p = add("labels", "affordance labels: where the gripper closed, for the annotated frames before it")
    p.add_argument("action", choices=("extract",))
    p.add_argument("--recordings", default="recordings")
    p.add_argument("--horizon", type=int, default=30, help="frames labelled before each interaction (2 s)")
    p.add_argument("--out", help="output .npz (default: <recordings>/affordance_labels.npz)")
    p = add("train", "train a model from the recordings (affordance)")
    p.add_argument("what", choices=("affordance",))
    p.add_argument("--recordings", default="recordings")
    p.add_argument("--out", help="run folder (default: models/affordance-<time>)")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--minutes", type=float, help="wall-clock budget: no epoch starts that would end past it")
    p.add_argument("--data-fraction", type=float, default=1.0, help="share of training windows to use")
    p.add_argument("--val-fraction", type=float, default=0.2,
                   help="windows starting in this last share of each recording validate")
    p.add_argument("--size", type=int, default=128, help="input image size (multiple of 32)")
    p.add_argument("--width", type=int, default=32, help="channels of the first encoder stage")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--counterfactual-weight", type=float, default=0.1,
                   help="weight of the counterfactual-instruction loss (0: off, the reference's training)")
    p = add("evaluate", "a trained model's validation errors and language check (affordance)")
    p.add_argument("what", choices=("affordance",))
    p.add_argument("--checkpoint", required=True, help="run folder from `train affordance`")
    p.add_argument("--recordings", default="recordings", help="the recordings it was trained on")
    p.add_argument("--no-language", action="store_true", help="skip the red/blue block language check")
    p = add("predict", "run a trained model on a recorded frame (affordance)")
    p.add_argument("what", choices=("affordance",))
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--recording", required=True)
    p.add_argument("--frame", type=int, required=True)
    p.add_argument("--text", required=True)
    p = add("cache", "build the training cache (numpy memmaps) of every recording")
    p.add_argument("action", choices=("build",))
    p.add_argument("--recordings", default="recordings")
    p.add_argument("--static-size", type=int, default=128)
    p.add_argument("--gripper-size", type=int, default=84)
    return parser


_COMMANDS = {
    "serve": _serve, "tasks": _tasks, "expert": _expert, "chains": _chains, "play": _play, "collect": _collect,
    "info": _info, "recover": _recover, "annotate": _annotate, "cache": _cache, "labels": _labels,
    "train": _train, "evaluate": _evaluate, "predict": _predict,
}


def _print_human(result: dict) -> None:
    for key, value in result.items():
        if isinstance(value, (list, dict)) and len(json.dumps(value)) > 200:
            value = f"<{len(value)} entries; use --json>"
        print(f"{key}: {value}")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help")):
        argv = ["serve", *argv]  # serve is the default command: `hulc2-app --port 9000`
    args = _parser().parse_args(argv)
    command = args.command
    try:
        result = _COMMANDS[command](args)
    except UsageError as exc:
        print(f"hulc2-app {command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"hulc2-app {command}: interrupted", file=sys.stderr)
        return 130
    if result is None:
        return 0
    if args.json:
        print(json.dumps(result, indent=2, default=float))
    else:
        _print_human(result)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
