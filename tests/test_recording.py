import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hulc2_app.record import schemas
from hulc2_app.record.reader import Recording
from hulc2_app.record.recorder import RecordingError
from hulc2_app.record.recovery import recover, recover_all
from hulc2_app.record.session import EnvRecording
from hulc2_app.record.summary import inspect
from hulc2_app.tasks.play import scripted_play

ROOT = Path(__file__).resolve().parents[1]
JS_READER = ROOT / "tests/js/read_mcap.mjs"


@pytest.fixture(scope="module")
def recording(render_env, tmp_path_factory):
    """30 s of scripted play, recorded; also what was fed to the recorder, for comparison."""
    folder = tmp_path_factory.mktemp("recordings")
    session = EnvRecording(render_env, folder, source="scripted", seed=4)
    fed = []

    def on_step(action, obs, info):
        fed.append({"robot_obs": session._obs["robot_obs"].copy(), "state": session._obs["state"].copy(),
                    "rel": info.rel.copy()})
        session.step(action, obs, info)

    report = scripted_play(render_env, 450, 4, on_step=on_step, on_reset=session.start,
                           on_event=lambda e: session.recorder.event("task", task=e.task, start_frame=e.start_step,
                                                                      end_frame=e.end_step, success=e.success))
    path = session.close()
    return path, fed, report


def independent_read(path: Path) -> dict:
    if shutil.which("node") is None or not (ROOT / "tests/js/node_modules/@mcap/core").exists():
        pytest.fail("the independent MCAP reader needs node and `npm install` in tests/js (./dev test does both)")
    out = subprocess.run(["node", str(JS_READER), str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_every_step_is_a_frame_and_frames_read_back(recording, render_env):
    path, fed, report = recording
    assert path.name.endswith(".mcap") and not path.with_name(path.name + ".part").exists()
    summary = inspect(path)
    assert not summary.damaged and summary.frames == report.steps == len(fed) == 450
    assert summary.duration_s == pytest.approx(30.0)
    with Recording(path) as rec:
        for k in (0, 17, 233, 449):
            frame = rec.frame(k)
            np.testing.assert_array_equal(frame["robot_obs"], fed[k]["robot_obs"])
            np.testing.assert_array_equal(frame["state"], fed[k]["state"])
            np.testing.assert_allclose(frame["rel"], fed[k]["rel"])
            assert frame["rgb_static"].shape == (200, 200, 3) and frame["rgb_gripper"].shape == (84, 84, 3)
        frames = list(rec.iter_frames(100, 130, images=False))
        assert [f["frame"] for f in frames] == list(range(100, 130))
        with pytest.raises(IndexError):
            rec.frame(450)
        events = rec.events()
        tasks = [e for e in events if e["kind"] == "task"]
        assert len(tasks) == report.attempted
        assert {e["kind"] for e in events} >= {"gripper_open", "gripper_close", "task"}
        assert rec.metadata["scene_hash"] == render_env.scene_hash and rec.metadata["source"] == "scripted"
        assert json.loads(rec.metadata["cameras"])["static"]["width"] == 200


def test_recorded_state_restores_the_scene(recording, render_env):
    path, fed, _ = recording
    with Recording(path) as rec:
        frame = rec.frame(300)
    render_env.set_state(frame["state"])
    np.testing.assert_array_equal(render_env.robot_obs(), frame["robot_obs"])
    np.testing.assert_array_equal(render_env.scene_obs(), frame["scene_obs"])


def test_size_per_recorded_minute_is_within_budget(recording):
    path, _, report = recording
    megabytes_per_minute = path.stat().st_size / 1e6 / (report.steps / 15 / 60)
    assert megabytes_per_minute <= 5.0


def test_an_independent_mcap_implementation_reads_it(recording):
    path, _, report = recording
    result = independent_read(path)
    topics = result["topics"]
    assert topics[schemas.STATIC_IMAGE] == {"schema": "foxglove.CompressedImage", "encoding": "protobuf", "messages": 450}
    assert topics[schemas.GRIPPER_IMAGE]["messages"] == 450
    assert topics[schemas.STATIC_CALIBRATION]["schema"] == "foxglove.CameraCalibration"
    assert topics[schemas.TF]["schema"] == "foxglove.FrameTransforms" and topics[schemas.TF]["messages"] == 450
    for topic in (schemas.ROBOT_OBS, schemas.SCENE_OBS, schemas.ACTION, schemas.SIM_STATE):
        assert topics[topic]["encoding"] == "json" and topics[topic]["messages"] == 450
    assert result["metadata"]["hulc2_app"]["control_hz"] == "15.0"
    assert 30 <= result["chunks"] <= 31  # one per second, and the last events


def test_sigkill_loses_at_most_one_second(tmp_path):
    process = subprocess.Popen([sys.executable, str(ROOT / "tests/helpers/record_until_killed.py"), str(tmp_path)],
                               stdout=subprocess.PIPE, text=True)
    written = 0
    deadline = time.time() + 120
    for line in process.stdout:
        written = int(line)
        if written >= 100 or time.time() > deadline:
            break
    process.send_signal(signal.SIGKILL)
    rest = process.stdout.read().split()
    written = int(rest[-1]) if rest else written
    process.wait()
    part = tmp_path / "crash.mcap.part"
    assert part.exists() and not (tmp_path / "crash.mcap").exists()
    assert inspect(part).damaged
    results = recover_all(tmp_path)
    assert len(results) == 1 and results[0].recovered == str(tmp_path / "crash.mcap")
    kept = inspect(tmp_path / "crash.mcap")
    assert not kept.damaged and kept.recovered
    assert written - 15 <= kept.frames <= written, (written, kept.frames)
    assert Path(results[0].kept_original).exists(), "the original must be kept"
    assert independent_read(tmp_path / "crash.mcap")["topics"][schemas.ROBOT_OBS]["messages"] == kept.frames
    with Recording(tmp_path / "crash.mcap") as rec:
        assert rec.frame(kept.frames - 1)["frame"] == kept.frames - 1


@pytest.mark.parametrize("damage", ["truncated", "corrupt", "not_mcap", "empty"])
def test_damaged_files_are_reported_not_crashed_on(recording, tmp_path, damage):
    path, _, _ = recording
    data = path.read_bytes()
    bad = tmp_path / f"{damage}.mcap"
    if damage == "truncated":
        bad.write_bytes(data[: len(data) // 3])
    elif damage == "corrupt":
        middle = bytearray(data)
        middle[len(data) // 2: len(data) // 2 + 4000] = bytes(4000)
        bad.write_bytes(bytes(middle))
    elif damage == "not_mcap":
        bad.write_text("this is a text file, not a recording\n")
    else:
        bad.write_bytes(b"")
    summary = inspect(bad, verify=True)
    assert summary.damaged and summary.problem
    with pytest.raises(RecordingError, match="damaged|cannot be opened"):
        with Recording(bad) as rec:  # a corrupt middle is found when its frames are read
            for _ in rec.iter_frames():
                pass
    out = subprocess.run([sys.executable, "-m", "hulc2_app.cli", "info", str(bad), "--json"], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and json.loads(out.stdout)["damaged"] is True
    if damage in ("truncated", "corrupt"):
        result = recover(bad)
        fixed = inspect(result.recovered)
        assert not fixed.damaged and 0 < fixed.frames < 450
        assert Path(result.kept_original).read_bytes() == bad_bytes(damage, data)
    else:
        with pytest.raises(RecordingError, match="not an MCAP|is empty"):
            recover(bad)
        assert bad.exists()


def bad_bytes(damage: str, data: bytes) -> bytes:
    if damage == "truncated":
        return data[: len(data) // 3]
    middle = bytearray(data)
    middle[len(data) // 2: len(data) // 2 + 4000] = bytes(4000)
    return bytes(middle)


def test_a_complete_file_needs_no_recovery(recording):
    with pytest.raises(RecordingError, match="nothing to recover"):
        recover(recording[0])
