"""Recovery under damage and crashes: one bad file never stops the rest, a live recording is never
touched, damaged chunks are stepped over, and a crash at any moment of recovery loses nothing."""

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from helpers.recordings import chunk_offsets, flipped

from hulc2_app.record import schemas
from hulc2_app.record.reader import Recording
from hulc2_app.record.recorder import RecordingError, try_lock
from hulc2_app.record.recovery import ORIGINALS, finish_interrupted, recover, recover_all
from hulc2_app.record.session import EnvRecording
from hulc2_app.record.summary import inspect
from hulc2_app.tasks.play import scripted_play

ROOT = Path(__file__).resolve().parents[1]
FRAMES = 150  # ten chunks


@pytest.fixture(scope="module")
def finished(render_env, tmp_path_factory) -> Path:
    """Ten seconds of scripted play, recorded and finalised."""
    session = EnvRecording(render_env, tmp_path_factory.mktemp("source"), source="scripted", seed=8, name="ten")
    scripted_play(render_env, FRAMES, 8, on_step=session.step, on_reset=session.start)
    return session.close()


def _unfinished(finished: Path, folder: Path, name: str, keep: float = 0.8) -> Path:
    """The recording as a crash would leave it: cut off part-way, with the in-progress suffix."""
    data = finished.read_bytes()
    path = folder / f"{name}{schemas.PART_SUFFIX}"
    path.write_bytes(data[: int(len(data) * keep)])
    return path


def test_one_bad_file_never_stops_the_rest(finished, tmp_path):
    (tmp_path / "a-empty.mcap.part").write_bytes(b"")
    (tmp_path / "b-text.mcap.part").write_text("not a recording\n")
    (tmp_path / "c-folder.mcap.part").mkdir()
    good = _unfinished(finished, tmp_path, "d-good")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file() and p != good}
    results = {Path(r.original).name: r for r in recover_all(tmp_path)}
    assert "empty" in results["a-empty.mcap.part"].left_alone
    assert "not an MCAP" in results["b-text.mcap.part"].left_alone
    assert "not a file" in results["c-folder.mcap.part"].left_alone
    assert results["d-good.mcap.part"].recovered == str(tmp_path / "d-good.mcap")
    assert 0 < inspect(tmp_path / "d-good.mcap").frames < FRAMES
    for name, data in before.items():  # what could not be recovered is left exactly as it was
        assert (tmp_path / name).read_bytes() == data
    out = subprocess.run([sys.executable, "-m", "hulc2_app.cli", "recover", str(tmp_path)], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and "Traceback" not in out.stderr
    assert "left a-empty.mcap.part alone" in out.stderr and "left b-text.mcap.part alone" in out.stderr


def test_a_live_recording_is_never_touched(render_env, tmp_path):
    session = EnvRecording(render_env, tmp_path, source="teleop", name="live")
    obs = render_env.reset(seed=2)
    session.start(obs)
    action = np.zeros(7)
    action[6] = 1.0
    for _ in range(40):
        obs, info = render_env.step(action)
        session.step(action, obs, info)
    with open(session.recorder.path, "rb") as other:
        assert not try_lock(other), "a recording being written must hold its lock"
    results = recover_all(tmp_path)  # what a second app on the same folder does at start-up
    assert len(results) == 1 and "being recorded" in results[0].left_alone
    out = subprocess.run([sys.executable, "-m", "hulc2_app.cli", "recover", str(session.recorder.path)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "being recorded" in out.stderr and "Traceback" not in out.stderr
    for _ in range(20):
        obs, info = render_env.step(action)
        session.step(action, obs, info)
    path = session.close()
    assert inspect(path, verify=True).frames == 60 and not (tmp_path / ORIGINALS).exists()


def test_a_flipped_chunk_loses_only_its_own_second(finished, tmp_path):
    bad = flipped(finished, tmp_path, chunk=4)
    original = bad.read_bytes()
    summary = inspect(bad, verify=True)
    assert summary.damaged and "after frame 59" in summary.problem
    with Recording(bad) as rec, pytest.raises(RecordingError, match="after frame 59"):
        for _ in rec.iter_frames(images=False):
            pass
    result = recover(bad)
    assert result.lost == [(60, 15)] and result.frames == FRAMES - 15
    # flipped compressed bytes fail zstd itself or, when they still decompress, the chunk's checksum: which one
    # depends on the recording's bytes (its timestamps differ from run to run)
    assert "frames 60-74" in result.problem and ("checksum" in result.problem or "unreadable" in result.problem)
    assert Path(result.kept_original).read_bytes() == original
    fixed = inspect(bad, verify=True)
    assert not fixed.damaged and fixed.recovered and fixed.frames == FRAMES - 15 and fixed.lost == [(60, 15)]
    assert fixed.jumps == [59]
    with Recording(bad) as rec, Recording(finished) as source:
        assert [f["frame"] for f in rec.iter_frames(images=False)] == list(range(FRAMES - 15))
        np.testing.assert_array_equal(rec.frame(59)["state"], source.frame(59)["state"])
        np.testing.assert_array_equal(rec.frame(60)["state"], source.frame(75)["state"])
        np.testing.assert_array_equal(rec.frame(134)["rgb_static"], source.frame(149)["rgb_static"])
        kept_events = [e for e in source.events() if not 60 <= e["frame"] < 75]
        assert len(rec.events()) == len(kept_events)


def test_the_first_chunk_lost_keeps_the_rest(finished, tmp_path):
    """The first chunk holds the channel definitions; later chunks are still named and kept."""
    result = recover(flipped(finished, tmp_path, chunk=0))
    assert result.lost == [(0, 15)] and result.frames == FRAMES - 15
    with Recording(result.recovered) as rec:
        assert rec.frame(0)["rgb_static"].shape == (200, 200, 3)


def _recover_killed_before_swap(path: Path) -> None:
    """Run recovery in a child that SIGKILLs itself right before the new file replaces the old."""
    code = ("import os, signal, sys\n"
            "import hulc2_app.record.recovery as r\n"
            "r.os.replace = lambda *a: os.kill(os.getpid(), signal.SIGKILL)\n"
            "r.recover(sys.argv[1])\n")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, timeout=120)
    assert out.returncode == -signal.SIGKILL


def test_sigkill_during_recovery_loses_nothing(finished, tmp_path):
    part = _unfinished(finished, tmp_path, "crashed")
    data = part.read_bytes()
    _recover_killed_before_swap(part)
    assert part.read_bytes() == data and (tmp_path / "crashed.mcap.recovering").exists()
    results = recover_all(tmp_path)  # start-up: roll back, then recover
    assert len(results) == 1 and results[0].recovered == str(tmp_path / "crashed.mcap")
    assert not (tmp_path / "crashed.mcap.recovering").exists() and not part.exists()
    assert [p.name for p in (tmp_path / ORIGINALS).iterdir()] == ["crashed.mcap.part"]
    assert (tmp_path / ORIGINALS / "crashed.mcap.part").read_bytes() == data


def test_what_an_older_version_left_half_way_is_put_back(finished, tmp_path):
    """Older versions moved the original away first: a kill then left it only in originals/."""
    part = _unfinished(finished, tmp_path, "old")
    (tmp_path / ORIGINALS).mkdir()
    data = part.read_bytes()
    shutil.move(part, tmp_path / ORIGINALS / part.name)
    (tmp_path / "old.mcap.recovering").write_bytes(data[:100])
    assert finish_interrupted(tmp_path) == []
    assert part.read_bytes() == data
    assert recover_all(tmp_path)[0].recovered == str(tmp_path / "old.mcap")


def test_originals_are_never_overwritten(finished, tmp_path):
    (tmp_path / ORIGINALS).mkdir()
    earlier = tmp_path / ORIGINALS / "same.mcap.part"
    earlier.write_bytes(b"an earlier original of the same name")
    part = _unfinished(finished, tmp_path, "same")
    data = part.read_bytes()
    result = recover(part)
    assert earlier.read_bytes() == b"an earlier original of the same name"
    assert Path(result.kept_original).name == "same.1.mcap.part" and Path(result.kept_original).read_bytes() == data


@contextlib.contextmanager
def _as_nobody():
    """Run as another user for a moment (as root, permissions would not apply)."""
    os.setegid(65534)
    os.seteuid(65534)
    try:
        yield
    finally:
        os.seteuid(0)
        os.setegid(0)


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to act as another user")
def test_an_unreadable_file_gets_a_message(finished, capsys):
    from hulc2_app.annotate.store import AnnotationStore
    from hulc2_app.cli import main

    with tempfile.TemporaryDirectory() as top:  # pytest's folders are closed to other users
        _unreadable_files(finished, Path(top), capsys, main, AnnotationStore)


def _unreadable_files(finished, tmp_path, capsys, main, AnnotationStore):
    folder = tmp_path / "recordings"
    folder.mkdir()
    part = _unfinished(finished, folder, "private")
    done = folder / "private-done.mcap"
    shutil.copy(finished, done)
    AnnotationStore(folder / "annotations.sqlite3")
    commands = [["info", str(done)], ["recover", str(part)], ["recover", str(folder)],
                ["annotate", "auto", "--recordings", str(folder)], ["labels", "extract", "--recordings", str(folder)],
                ["cache", "build", "--recordings", str(folder)]]
    for command in commands:  # as root first: every module they need is imported
        main([*command, "--json", "--quiet"])
    for made in ("private.mcap", "affordance_labels.npz", ORIGINALS, ".cache"):  # root's, not writable by others
        shutil.rmtree(folder / made) if (folder / made).is_dir() else (folder / made).unlink()
    part = _unfinished(finished, folder, "private")
    for p in (part, done):
        p.chmod(0o000)
    for p in [tmp_path, folder, *folder.glob("annotations.sqlite3*")]:
        p.chmod(0o777)
    capsys.readouterr()
    with _as_nobody():
        if not os.access(ROOT / "scenes" / "playtable.xml", os.R_OK, effective_ids=True):  # the env reads it
            pytest.skip("this checkout is not readable by other users (a private folder)")
        codes = [main([*command, "--json", "--quiet"]) for command in commands]
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    assert codes[1] == 2 and "Permission denied" in out.err  # recover FILE: one line, exit 2
    assert codes.count(0) == len(commands) - 1
    assert out.out.count("Permission denied") >= 4, out.out  # info, the folder's recovery, auto and cache


def _damages(data: bytes) -> dict[str, bytes]:
    """Two dozen ways a recording can be damaged: cut, flipped, zeroed, overwritten, foreign."""
    chunks = chunk_offsets(data)
    n = len(data)
    rng = np.random.default_rng(0)
    out = {f"cut at {f:.2f}": data[: int(n * f)] for f in (0.001, 0.01, 0.2, 0.5, 0.77, 0.99, 0.9999)}
    for name, at in (("header", 12), ("metadata", 200), ("first chunk", chunks[0] + 40), ("a chunk header", chunks[6] + 3),
                     ("a chunk's length", chunks[3] + 2), ("the summary", n - 400), ("the footer", n - 20),
                     ("the middle", n // 2), ("the last chunk", chunks[-1] + 100)):
        flipped = bytearray(data)
        flipped[at:at + 32] = bytes(b ^ 0xFF for b in flipped[at:at + 32])
        out[f"flipped {name}"] = bytes(flipped)
    zeroed = bytearray(data)
    zeroed[n // 3: n // 3 + 50_000] = bytes(50_000)
    out["50 kB zeroed"] = bytes(zeroed)
    out["random bytes after the magic"] = data[:8] + rng.bytes(5000)
    out["magic only"] = data[:8]
    out["two files glued"] = data[: n // 2] + data
    out["wrong magic"] = b"\x89MCAP1\r\n" + data[8:]
    out["text"] = b"definitely not a recording\n"
    out["empty"] = b""
    out["chunks without a start"] = data[:8] + data[chunks[5]:]
    return out


def test_two_dozen_damaged_files_never_raise_and_keep_their_bytes(finished, tmp_path):
    damages = _damages(finished.read_bytes())
    assert len(damages) >= 24
    for i, (what, data) in enumerate(damages.items()):
        path = tmp_path / f"d{i:02d}.mcap.part"
        path.write_bytes(data)
        summary = inspect(path, verify=True)
        assert summary.damaged or summary.in_progress, what
        try:
            result = recover(path)
        except RecordingError:
            assert path.read_bytes() == data, f"{what}: a file that cannot be recovered is left as it was"
            continue
        assert Path(result.kept_original).read_bytes() == data, what
        if result.recovered:
            fixed = inspect(result.recovered, verify=True)
            assert not fixed.damaged and fixed.frames == result.frames <= FRAMES, what
            if "metadata was unreadable" in result.problem:
                with pytest.raises(RecordingError, match="no readable hulc2_app metadata"):
                    Recording(result.recovered)
                continue
            with Recording(result.recovered) as rec:
                assert [f["frame"] for f in rec.iter_frames(images=False)] == list(range(result.frames)), what
