"""Commands on recorded data: collecting, inspecting, recovering, annotating, caching, labelling."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

from hulc2_app.cli.common import AddCommand, UsageError, open_store, say
from hulc2_app.config import DATA, FOLDERS
from hulc2_app.untrusted import terminal_text


def _collect(args: argparse.Namespace) -> dict:
    from hulc2_app.record.collect import MAX_WORKERS, collect

    if not 0 < args.minutes < math.inf:  # NaN too
        raise UsageError("--minutes must be a positive, finite number")
    if not 1 <= args.workers <= MAX_WORKERS:
        raise UsageError(f"--workers must be between 1 and {MAX_WORKERS} (one process and one file each)")
    if args.seed < 0:
        raise UsageError("--seed must be >= 0")
    report = collect(args.minutes, args.workers, args.out, args.seed, show_progress=not args.quiet)
    from hulc2_app.config import SimConfig

    return report.to_dict(SimConfig().control_hz)


def _check_path(path: str) -> None:
    """UsageError naming what the path really is when it is neither a folder nor a file to read (missing, a symlink
    loop, a broken link), rather than "does not exist" for all of them."""
    from hulc2_app.record.summary import path_problem

    problem = None if os.path.isdir(path) else path_problem(Path(path))
    if problem is not None:
        raise UsageError(f"{path}: {problem}")


def _info(args: argparse.Namespace) -> dict:
    from hulc2_app.record.summary import inspect

    _check_path(args.path)
    return inspect(args.path, verify=True).to_dict()


def _recover(args: argparse.Namespace) -> dict:
    from hulc2_app.record.recovery import recover, recover_all

    _check_path(args.path)
    results = recover_all(args.path) if os.path.isdir(args.path) else [recover(args.path)]
    if not args.json:  # one line per file; the lists below are for --json
        for result in results:
            say(result.describe(), file=sys.stderr)
    return {"recovered": [r.__dict__ for r in results if not r.left_alone],
            "left_alone": [{"path": r.original, "why": r.left_alone} for r in results if r.left_alone]}


def _annotate(args: argparse.Namespace) -> dict:
    from hulc2_app.annotate.auto import auto_annotate, scan

    if not os.path.isdir(args.recordings):
        raise UsageError(f"no recordings folder at {args.recordings}")
    store = open_store(args.recordings)
    if args.action == "auto":
        with _progress_bar("annotate", args) as progress:
            try:
                return auto_annotate(args.recordings, store, fraction=args.fraction, seed=args.seed,
                                     on_progress=progress).to_dict()
            except ValueError as exc:
                raise UsageError(str(exc)) from None
    scan(args.recordings, store)
    if args.action == "stats":
        from hulc2_app.tasks.catalog import TASKS

        return {**store.coverage(tasks=TASKS), "skipped": store.unreadable()}
    if not args.out:
        raise UsageError("annotate export needs --out PATH")
    path = store.export_calvin(args.out) if args.format == "calvin" else store.export_json(args.out)
    # rows another tool wrote that are not a window's are left out of the export: name each
    return {"exported": str(path), "windows": len(store.windows()), "skipped": store.unreadable()}


def _cache(args: argparse.Namespace) -> dict:
    from tqdm import tqdm

    from hulc2_app.annotate.auto import UNREADABLE, recording_files, unreadable_reason
    from hulc2_app.record.cache import CacheConfig, CacheError, build_cache, prune_caches

    if not os.path.isdir(args.recordings):
        raise UsageError(f"no recordings folder at {args.recordings}")
    root = FOLDERS.cache_root(args.recordings)
    if args.action == "prune":
        report = prune_caches(args.recordings, root, dry_run=args.dry_run)
        if not args.json:  # one line per folder; the lists are for --json
            for line in report.describe():
                say(line, file=sys.stderr)
        return report.to_dict()
    if args.dry_run:
        raise UsageError("--dry-run is for cache prune; cache build always builds")
    try:
        config = CacheConfig(args.static_size, args.gripper_size)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    paths, outside = recording_files(args.recordings)
    built, skipped = [], [{"recording": path.name, "problem": problem} for path, problem in outside]
    for path in tqdm(paths, desc="cache", unit="recording", file=sys.stderr, disable=args.quiet):
        try:
            cached = build_cache(path, root, config)
            built.append({"recording": path.name, "frames": cached.frames, "folder": str(cached.folder)})
        except CacheError as exc:  # one bad file: the rest are still built
            skipped.append({"recording": path.name, "problem": str(exc)})
        except UNREADABLE as exc:
            skipped.append({"recording": path.name, "problem": unreadable_reason(exc)})
    return {"built": built, "skipped": skipped}


def _labels(args: argparse.Namespace) -> dict:
    from hulc2_app.annotate.labels import extract_labels

    if not os.path.isdir(args.recordings):
        raise UsageError(f"no recordings folder at {args.recordings}")
    if args.horizon < 1:
        raise UsageError("--horizon must be at least 1 frame")
    store = open_store(args.recordings)  # a damaged store is refused before any bar is drawn
    with _progress_bar("labels", args) as progress:
        return extract_labels(args.recordings, store, args.horizon, args.out, progress)


@contextlib.contextmanager
def _progress_bar(what: str, args: argparse.Namespace) -> Iterator[Callable[[float, str], None]]:
    """A folder job's progress (annotate/auto.py Progress) on stderr: a percentage bar, or with --json the progress
    lines the Train tab reads (progress_lines); nothing with --quiet."""
    from tqdm import tqdm

    from hulc2_app.annotate.auto import no_progress, progress_lines

    if args.quiet or args.json:
        yield no_progress if args.quiet else progress_lines(sys.stderr)
        return
    with tqdm(total=100, desc=what, unit="%", file=sys.stderr, bar_format="{desc}: {percentage:3.0f}%|{bar}| {postfix}") as bar:
        def progress(fraction: float, text: str) -> None:
            bar.n = round(100 * fraction)
            bar.set_postfix_str(terminal_text(text))  # refreshes the bar; text names files

        yield progress


def add_commands(add: AddCommand) -> None:
    """Register this group's commands and their arguments."""
    p = add("collect", "scripted play recorded to MCAP by parallel workers (one file per worker)", _collect)
    p.add_argument("--minutes", type=float, default=DATA.collect_minutes, help="simulated minutes in total")
    p.add_argument("--workers", type=int, default=DATA.collect_workers)
    p.add_argument("--out", default=FOLDERS.recordings)
    p.add_argument("--seed", type=int, default=0)
    p = add("info", "summary of a recording (frames, duration, channels, damaged or not)", _info)
    p.add_argument("path")
    p = add("recover", "recover an unfinished or damaged recording (or every unfinished one in a folder)", _recover)
    p.add_argument("path")
    p = add("annotate", "language annotations: auto-annotate, coverage statistics, export", _annotate)
    p.add_argument("action", choices=("auto", "stats", "export"))
    p.add_argument("--recordings", default=FOLDERS.recordings)
    p.add_argument("--fraction", type=float, default=DATA.annotate_fraction, help="annotated windows per frame (CALVIN: 0.01)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--format", choices=("calvin", "json"), default="calvin")
    p.add_argument("--out", help="export file (.npy for calvin, .json for json)")
    p = add("labels", "affordance labels: where the gripper closed, for the annotated frames before it", _labels)
    p.add_argument("action", choices=("extract",))
    p.add_argument("--recordings", default=FOLDERS.recordings)
    p.add_argument("--horizon", type=int, default=DATA.label_horizon, help="frames labelled before each interaction (2 s)")
    p.add_argument("--out", help=f"output .npz (default: <recordings>/{FOLDERS.labels})")
    p = add("cache", "build the training cache (numpy memmaps) of every recording, or prune stale caches", _cache)
    p.add_argument("action", choices=("build", "prune"))
    p.add_argument("--recordings", default=FOLDERS.recordings)
    p.add_argument("--dry-run", action="store_true", help="prune: say what would be removed, remove nothing")
    p.add_argument("--static-size", type=int, default=DATA.cache_static_size)
    p.add_argument("--gripper-size", type=int, default=DATA.cache_gripper_size)
