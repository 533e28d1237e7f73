"""`train policy` and `evaluate policy` from the command line: a tiny run end to end, and bad input refused."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENCODERS = ["--static-encoder", str(ROOT / "models" / "demo-affordance"),
            "--gripper-encoder", str(ROOT / "models" / "demo-gripper-encoder")]


def _cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hulc2_app.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def recordings(recorded, tmp_path_factory):
    folder = tmp_path_factory.mktemp("policy-cli") / "recordings"
    shutil.copytree(recorded[0], folder, ignore=shutil.ignore_patterns(".cache"))
    return folder


@pytest.mark.parametrize("obs", ["vision", "state"])
def test_train_then_evaluate_a_policy_from_the_command_line(recordings, tmp_path, obs):
    out = tmp_path / "run"
    trained = _cli("train", "policy", "--recordings", str(recordings), "--out", str(out), "--obs", obs,
                   "--epochs", "1", "--val-fraction", "0.45", *ENCODERS, "--json")
    assert trained.returncode == 0, trained.stderr[-2000:]
    report = json.loads(trained.stdout)
    assert {"val_nll", "val_gripper_accuracy"} <= set(report["best"])
    meta = json.loads((out / "config.json").read_text())
    assert meta["kind"] == "policy" and (meta["encoders"] is None) == (obs == "state")
    evaluated = _cli("evaluate", "policy", "--checkpoint", str(out), "--tasks", "open_drawer", "--trials", "1",
                     "--start", "handover", "--quiet", "--json")
    assert evaluated.returncode == 0, evaluated.stderr[-2000:]
    result = json.loads(evaluated.stdout)
    trial, = result["trials"]
    assert trial["task"] == "open_drawer" and 1 <= trial["steps"] <= 180
    assert trial["success"] or trial["reason"] in ("budget", "gave_up", "error")


def test_bad_input_gets_one_line_and_exit_2_and_writes_nothing(recordings, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    unannotated = tmp_path / "unannotated"
    shutil.copytree(recordings, unannotated, ignore=shutil.ignore_patterns(".cache", "annotations.sqlite3*"))
    out = tmp_path / "never"
    for args, words in [
        (("train", "policy", "--recordings", str(empty), "--obs", "state"), "no recordings"),
        (("train", "policy", "--recordings", str(unannotated), "--obs", "state"), "no language annotations"),
        (("train", "policy", "--recordings", str(recordings), "--lr", "nan"), "lr"),
        (("train", "policy", "--recordings", str(recordings), "--static-encoder", str(tmp_path / "gone"),
          "--gripper-encoder", str(tmp_path / "gone")), "no encoder checkpoint"),
        (("evaluate", "policy", "--checkpoint", str(tmp_path / "gone")), "not a policy checkpoint"),
        (("evaluate", "policy", "--checkpoint", str(ROOT / "models" / "demo-affordance")), "not a policy"),
    ]:
        result = _cli(*args, "--out", str(out)) if args[0] == "train" else _cli(*args)
        assert result.returncode == 2, (args, result.stderr[-1500:])
        lines = [line for line in result.stderr.splitlines() if line.startswith("hulc2-app ")]
        assert len(lines) == 1 and words in lines[0].lower(), (args, result.stderr[-1500:])
        assert "Traceback" not in result.stderr
    assert not out.exists()
    bad = tmp_path / "paraphrases.json"
    bad.write_text('{"open_drawer": "not a list"}')
    result = _cli("evaluate", "policy", "--checkpoint", str(tmp_path / "gone"), "--paraphrases", str(bad))
    assert result.returncode == 2 and "Traceback" not in result.stderr
