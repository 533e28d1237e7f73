"""Damaged files and bad input get a message the user can act on, never a traceback, and are left as
they were: the annotation database, checkpoints, command-line numbers and text, and `collect`'s
workers when their parent is killed."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from hulc2_app.affordance.config import AffordanceConfig
from hulc2_app.affordance.model import AffordanceNet
from hulc2_app.affordance.predict import AffordancePredictor
from hulc2_app.affordance.runs import FORMAT_VERSION, active_run, list_runs, read_run, set_active
from hulc2_app.annotate.store import AnnotationStore, StoreError
from hulc2_app.language import DEFAULT_MODEL
from hulc2_app.record import cache
from hulc2_app.record.cache import CacheConfig, build_cache
from hulc2_app.record.recovery import recover
from hulc2_app.record.schemas import PART_SUFFIX
from hulc2_app.record.session import EnvRecording
from hulc2_app.tasks.play import scripted_play
from hulc2_app.training.checkpoint import CheckpointError, load_weights, save_weights
from hulc2_app.ui.errors import UserError
from hulc2_app.ui.models import ModelsController

TINY = AffordanceConfig(image_size=64, width=8, decoder_channels=(64, 32, 16, 8, 4))
NOT_UTF8 = b"lift the \xff\xfe block".decode("utf-8", "surrogateescape")  # what argv holds for such bytes


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hulc2_app.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def _refused(out: subprocess.CompletedProcess, *words: str) -> None:
    """Exit 2 with one line on stderr, no traceback, containing each of words."""
    assert out.returncode == 2, (out.returncode, out.stderr[-2000:])
    assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr[-2000:]
    for word in words:
        assert word in out.stderr, (word, out.stderr)


# ---------------------------------------------------------------- the annotation database
def _damaged_store(folder: Path, damage: str) -> Path:
    """recordings/annotations.sqlite3 with rows, then damaged as a crash, a bad copy or a user would."""
    path = folder / "annotations.sqlite3"
    store = AnnotationStore(path)
    for i in range(50):
        store.register_recording(f"rec-{i}", folder / f"{i}.mcap", 1000, 15.0)
        store.add(f"rec-{i}", 0, 40, f"open the drawer, take {i}" + " and again" * 20)
    data = path.read_bytes()
    assert len(data) > 5 * 4096
    damaged = {
        "truncated": data[: len(data) // 2],
        "overwritten": data[:4096] + bytes(np.random.default_rng(0).integers(0, 256, len(data) - 4096, np.uint8)),
        "random": bytes(np.random.default_rng(1).integers(0, 256, 20000, np.uint8)),
        "text": b"recording,start,end,text\nrec-0,0,40,open the drawer\n",
        "empty": b"",
    }[damage]
    path.write_bytes(damaged)
    return path


@pytest.mark.parametrize("damage", ["truncated", "overwritten", "random", "text", "empty"])
def test_a_damaged_annotation_database_is_refused_and_left_as_it_is(tmp_path, damage):
    path = _damaged_store(tmp_path, damage)
    before = path.read_bytes()
    with pytest.raises(StoreError) as refused:
        AnnotationStore(path)
    message = str(refused.value)
    assert str(path) in message and "is not a readable annotation database" in message
    assert ("Delete it or move it aside" if damage == "empty" else f"sqlite3 {path} .recover") in message
    assert path.read_bytes() == before, "the damaged file must not be touched"
    assert isinstance(refused.value, ValueError), "serve reports ValueErrors with their message"


def test_a_database_damaged_while_open_fails_each_call_with_the_message(tmp_path):
    path = _damaged_store(tmp_path, "truncated")
    path.unlink()
    store = AnnotationStore(path)
    store.register_recording("rec-a", tmp_path / "a.mcap", 1000, 15.0)
    path.write_bytes(_damaged_store(tmp_path / "other", "overwritten").read_bytes())
    before = path.read_bytes()
    for call in (store.windows, store.recordings, lambda: store.add("rec-a", 0, 40, "open the drawer")):
        with pytest.raises(StoreError, match="not a readable annotation database"):
            call()
    assert path.read_bytes() == before


@pytest.mark.parametrize("command", [("annotate", "stats"), ("annotate", "auto"), ("annotate", "export", "--out"),
                                     ("labels", "extract")])
def test_commands_on_a_damaged_database_say_what_to_do(tmp_path, command):
    path = _damaged_store(tmp_path, "truncated")
    before = path.read_bytes()
    out = () if command[-1] != "--out" else (str(tmp_path / "export.npy"),)
    _refused(_cli(*command, *out, "--recordings", str(tmp_path)), str(path), "Move it aside")
    assert path.read_bytes() == before


def test_an_empty_database_file_is_refused_by_the_command_line(tmp_path):
    path = _damaged_store(tmp_path, "empty")
    _refused(_cli("annotate", "stats", "--recordings", str(tmp_path)), "empty, 0 bytes")
    assert path.read_bytes() == b""


# ---------------------------------------------------------------- checkpoints
class _Code:
    """Unpickling this calls open(marker, "w"): a checkpoint that would run code if it were unpickled freely."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return open, (str(self.marker), "w")


def _saved_run(folder: Path, config: AffordanceConfig = TINY, weights: AffordanceNet | None = None) -> Path:
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({
        "format_version": FORMAT_VERSION, "kind": "affordance", "language_model": DEFAULT_MODEL,
        "depth_mean": 1.0, "depth_std": 0.1, "model": config.to_dict(), "train": {"val_fraction": 0.2, "seed": 0}}))
    save_weights(weights or AffordanceNet(config), folder / "model.pt")
    return folder


def _code_run(folder: Path) -> tuple[Path, Path]:
    """A run whose model.pt is a torch zip archive with code in its pickle; returns it and the marker."""
    _saved_run(folder)
    marker = folder.parent / "code-ran"
    torch.save({"encoder.stem.0.weight": _Code(marker)}, folder / "model.pt")
    return folder, marker


def test_a_checkpoint_with_code_is_listed_as_broken_never_active_and_never_run(tmp_path):
    _saved_run(tmp_path / "good")
    time.sleep(0.02)
    evil, marker = _code_run(tmp_path / "dropped-in")  # the newest run
    before = (evil / "model.pt").read_bytes()
    runs = {r.name: r for r in list_runs(tmp_path)}
    assert runs["good"].usable
    assert "is not a checkpoint of this app (it is not a plain tensor file; it may contain code, which is never run)" \
        in runs["dropped-in"].problem and "delete the folder or retrain" in runs["dropped-in"].problem
    assert active_run(tmp_path).name == "good"
    with pytest.raises(CheckpointError, match="may contain code"):
        set_active(tmp_path, "dropped-in")
    with pytest.raises(CheckpointError, match="may contain code") as refused:
        load_weights(AffordanceNet(TINY), evil / "model.pt")
    assert "weights_only" not in str(refused.value), "torch's advice to turn the safety off is not passed on"
    assert not marker.exists(), "the code in the file must never run"
    assert (evil / "model.pt").read_bytes() == before


@pytest.mark.parametrize("damage", ["truncated", "empty", "not_torch", "no_state_dict"])
def test_damaged_weights_are_a_checkpoint_error(tmp_path, damage):
    run = _saved_run(tmp_path / "run")
    weights = run / "model.pt"
    data = weights.read_bytes()
    if damage == "no_state_dict":
        torch.save([torch.zeros(3)], weights)
    else:
        weights.write_bytes({"truncated": data[: len(data) // 2], "empty": b"", "not_torch": b"hello"}[damage])
    before = weights.read_bytes()
    assert "is not a checkpoint of this app" in list_runs(tmp_path)[0].problem and active_run(tmp_path) is None
    with pytest.raises(CheckpointError, match="is not a checkpoint of this app"):
        AffordancePredictor(run, encoder=object())
    assert weights.read_bytes() == before


def test_weights_that_do_not_fit_the_config_are_a_checkpoint_error(tmp_path):
    wider = AffordanceConfig(image_size=64, width=16, decoder_channels=(64, 32, 16, 8, 4))
    run = _saved_run(tmp_path / "run", TINY, AffordanceNet(wider))  # config says width 8, weights are width 16
    assert "does not match its config.json" in list_runs(tmp_path)[0].problem and active_run(tmp_path) is None
    with pytest.raises(CheckpointError, match="does not match its config.json.*retrain it"):
        AffordancePredictor(run, encoder=object())
    state = AffordanceNet(TINY).state_dict()
    del state["head.weight"]
    torch.save(state, run / "model.pt")
    with pytest.raises(CheckpointError, match="1 weights missing"):
        load_weights(AffordanceNet(TINY), run / "model.pt")


def test_the_demo_checkpoint_still_loads_and_checks_quickly():
    demo = Path(__file__).resolve().parents[1] / "models" / "demo-affordance"
    read_run(demo)
    started = time.perf_counter()
    run = read_run(demo)
    assert run.usable, run.problem
    assert time.perf_counter() - started < 1.0, "listing runs reads each one's weights; it must stay cheap"


def test_predict_and_evaluate_report_a_code_checkpoint_in_one_line(tmp_path):
    evil, marker = _code_run(tmp_path / "models" / "dropped-in")
    (tmp_path / "recordings").mkdir()
    _refused(_cli("predict", "affordance", "--checkpoint", str(evil), "--recording", str(tmp_path / "r.mcap"),
                  "--frame", "0", "--text", "open the drawer"), "may contain code", "delete the folder or retrain")
    _refused(_cli("evaluate", "affordance", "--checkpoint", str(evil), "--recordings", str(tmp_path / "recordings")),
             "may contain code")
    assert not marker.exists()


def test_the_affordance_tab_names_the_broken_run(tmp_path):
    _code_run(tmp_path / "models" / "dropped-in")
    models = ModelsController(tmp_path / "models", tmp_path, AnnotationStore(tmp_path / "annotations.sqlite3"))
    assert models.active_run() is None and not models.runs()[0].usable
    with pytest.raises(UserError, match="no usable affordance model.*may contain code"):
        models.predict(np.zeros((200, 200, 3), np.uint8), "open the drawer", None)


# ---------------------------------------------------------------- command-line numbers and text
def test_text_that_is_not_utf8_is_refused():
    _refused(_cli("predict", "affordance", "--checkpoint", "models/demo-affordance", "--recording", "r.mcap",
                  "--frame", "0", "--text", NOT_UTF8), "--text", "not valid UTF-8")


@pytest.mark.parametrize("flags, words", [
    (("--minutes", "nan"), ("--minutes", "finite")),
    (("--minutes", "inf"), ("--minutes", "finite")),
    (("--minutes", "-1"), ("--minutes",)),
    (("--workers", "65", "--minutes", "0.001"), ("--workers", "64")),
    (("--seed", "-1"), ("--seed",)),
])
def test_collect_refuses_bad_numbers_before_any_work(tmp_path, flags, words):
    out = tmp_path / "out"
    _refused(_cli("collect", *flags, "--out", str(out), "--quiet"), *words)
    assert not out.exists()


@pytest.fixture(scope="module")
def short_recording(render_env, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("short")
    session = EnvRecording(render_env, folder, source="scripted", seed=0)
    scripted_play(render_env, 30, 0, on_step=session.step, on_reset=session.start)
    session.close()
    return folder


@pytest.mark.parametrize("flags", [("--static-size", "0"), ("--static-size", "-5"), ("--gripper-size", "0"),
                                   ("--static-size", "100000")])
def test_cache_build_refuses_bad_sizes_and_leaves_nothing(short_recording, flags):
    _refused(_cli("cache", "build", "--recordings", str(short_recording), *flags, "--quiet"), flags[0][2:].replace("-", " "))
    assert not (short_recording / ".cache").exists()


def test_a_failing_cache_build_leaves_no_building_folder(short_recording, tmp_path, monkeypatch):
    path = next(short_recording.glob("*.mcap"))
    calls = []

    def fail_on_the_tenth_frame(rgb, size):
        calls.append(size)
        if len(calls) == 20:  # two images a frame
            raise OSError("No space left on device")
        return rgb

    monkeypatch.setattr(cache, "resize_image", fail_on_the_tenth_frame)
    with pytest.raises(OSError, match="No space"):
        build_cache(path, tmp_path, CacheConfig(static_size=200, gripper_size=84))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("flags, word", [
    (("--minutes", "nan"), "--minutes"), (("--minutes", "inf"), "--minutes"), (("--minutes", "-2"), "--minutes"),
    (("--counterfactual-weight", "inf"), "--counterfactual-weight"),
    (("--counterfactual-weight", "nan"), "--counterfactual-weight"), (("--colour-swap", "nan"), "--colour-swap"),
    (("--data-fraction", "nan"), "--data-fraction"), (("--val-fraction", "nan"), "--val-fraction"),
    (("--seed", "-1"), "--seed"), (("--epochs", "0"), "--epochs"),
    (("--image-encoder", "frozen"), "needs --init"), (("--init", "/nonexistent-run"), "not an affordance checkpoint"),
])
def test_train_refuses_bad_numbers_before_loading_data(short_recording, tmp_path, flags, word):
    out = tmp_path / "run"
    _refused(_cli("train", "affordance", "--recordings", str(short_recording), "--out", str(out), *flags), word)
    assert not out.exists()


# ---------------------------------------------------------------- collect's workers end with it
def _children() -> dict[int, int]:
    """pid -> parent pid of every live (not zombie) process."""
    parents = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue  # ended meanwhile
            state, ppid = stat.rsplit(")", 1)[1].split()[:2]
            if state != "Z":
                parents[int(entry)] = int(ppid)
    return parents


def _descendants(root: int) -> set[int]:
    parents, found, frontier = _children(), set(), {root}
    while frontier:
        frontier = {pid for pid, ppid in parents.items() if ppid in frontier} - found
        found |= frontier
    return found


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
def test_killing_collect_ends_its_workers_and_leaves_a_recoverable_file(tmp_path):
    log = tmp_path / "collect.log"
    with open(log, "w") as stderr:
        parent = subprocess.Popen([sys.executable, "-m", "hulc2_app.cli", "collect", "--minutes", "5", "--workers", "1",
                                   "--out", str(tmp_path), "--quiet"], stdout=subprocess.DEVNULL, stderr=stderr)
    try:
        deadline, first, size = time.time() + 60, 0, 0
        while time.time() < deadline and not first < size:  # a second's chunk written after the header
            parts = list(tmp_path.glob(f"*{PART_SUFFIX}"))
            size = parts[0].stat().st_size if parts else 0
            first = first or size
            assert parent.poll() is None, log.read_text()[-2000:]
            time.sleep(0.2)
        assert first < size, "the worker never started writing"
        children = _descendants(parent.pid)
        assert children, "collect runs its worker as a child process"
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    deadline = time.time() + 10
    while time.time() < deadline and children & _children().keys():
        time.sleep(0.2)
    assert not children & _children().keys(), "processes outlived collect: " + " | ".join(
        Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ") for pid in children & _children().keys())
    part = next(tmp_path.glob(f"*{PART_SUFFIX}"))
    result = recover(part)
    assert result.recovered and result.frames >= 15, result
