"""The dataset cache per consumer (settings), its pruning, and per-frame feature arrays on real recordings."""

import fcntl
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from hulc2_app.cli import main
from hulc2_app.record import features
from hulc2_app.record.cache import BUILDING, CacheConfig, CacheError, build_cache, prune_caches, recording_key, settings_key
from hulc2_app.record.features import build_features, encoder_key, open_features
from hulc2_app.record.session import EnvRecording

BIG, SMALL = CacheConfig(static_size=128), CacheConfig(static_size=96, gripper_size=64)


FRAMES = 20


@pytest.fixture(scope="module")
def sources(render_env, tmp_path_factory) -> list[Path]:
    """Two short recordings of random rel actions from two seeds (FRAMES frames each)."""
    out = tmp_path_factory.mktemp("sources")
    paths = []
    for seed in (0, 1):
        rng = np.random.default_rng(seed)
        session = EnvRecording(render_env, out, source="scripted", seed=seed)
        session.start(render_env.reset(seed=seed))
        for _ in range(FRAMES):
            action = np.append(rng.uniform(-1, 1, 6), 1.0)
            session.step(action, *render_env.step(action))
        paths.append(session.close())
    return paths


@pytest.fixture
def folder(sources, tmp_path) -> Path:
    """A recordings folder of the test's own, holding copies of the two recordings."""
    out = tmp_path / "recordings"
    out.mkdir()
    for path in sources:
        shutil.copy2(path, out / path.name)
    return out


def _recordings(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.mcap"))


def _bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def _locked(folder: Path) -> int:
    """Hold folder's build lock, as a build in another process does."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    return fd


def _encoder(seed: int = 0, dim: int = 16):
    """A small deterministic encoder (mean colour per channel and a fixed random projection of an 8x8
    subsampling) and the list of batch sizes it was called with."""
    projection = np.random.default_rng(seed).normal(size=(8 * 8 * 3, dim - 3)) / 8
    calls = []

    def encode(images: np.ndarray) -> np.ndarray:
        calls.append(len(images))
        x = images.astype(np.float64) / 255
        n, h, w, _ = x.shape
        grid = x[:, :: h // 8, :: w // 8][:, :8, :8].reshape(n, -1)
        return np.concatenate([x.mean(axis=(1, 2)), grid @ projection], axis=1)

    return encode, calls


# ---------------------------------------------------------------- caches per settings
def test_caches_of_two_settings_of_one_recording_coexist(folder):
    path, root = _recordings(folder)[0], folder / ".cache"
    big, small = build_cache(path, root, BIG), build_cache(path, root, SMALL)
    assert big.folder != small.folder
    assert big["rgb_static"].shape[1:] == (128, 128, 3) and small["rgb_static"].shape[1:] == (96, 96, 3)
    assert [build_cache(path, root, c).folder for c in (BIG, SMALL, BIG)] == [big.folder, small.folder, big.folder]
    assert sorted(root.iterdir()) == sorted([big.folder, small.folder])


def test_a_changed_recording_loses_its_old_caches_at_the_next_build(folder):
    a, b = _recordings(folder)
    root = folder / ".cache"
    old = [build_cache(a, root, c).folder for c in (BIG, SMALL)]
    other = build_cache(b, root, BIG)
    shutil.copyfile(b, a)  # the same file name, other content
    new = build_cache(a, root, BIG)
    assert new.folder not in old and new.meta["recording_id"] == other.meta["recording_id"]
    assert sorted(root.iterdir()) == sorted([new.folder, other.folder]), "both old settings go, b's stays"


def test_a_build_in_progress_elsewhere_is_refused_and_a_crashed_one_replaced(folder):
    path, root = _recordings(folder)[0], folder / ".cache"
    building = root / f"{path.stem}-{recording_key(path)}-{settings_key(BIG)}{BUILDING}"
    building.mkdir(parents=True)
    lock = _locked(building)
    try:
        with pytest.raises(CacheError, match="being built by another process"):
            build_cache(path, root, BIG)
        assert building.is_dir()
    finally:
        os.close(lock)  # as if that process had died
    assert build_cache(path, root, BIG).frames > 0 and not building.exists()


# ---------------------------------------------------------------- prune
def test_prune_removes_the_caches_of_a_changed_recording(folder):
    a, b = _recordings(folder)
    root = folder / ".cache"
    old, kept = build_cache(a, root, BIG).folder, build_cache(b, root, BIG).folder
    shutil.copyfile(b, a)
    report = prune_caches(folder, root)
    assert [(Path(e["folder"]), e["why"]) for e in report.removed] == [(old, "its recording changed")]
    assert sorted(root.iterdir()) == [kept] and report.left_alone == []


def test_prune_removes_a_deleted_recordings_caches_and_crashed_builds_and_nothing_else(folder):
    a, b = _recordings(folder)
    root = folder / ".cache"
    kept = [build_cache(a, root, c).folder for c in (BIG, SMALL)]
    gone = [build_cache(b, root, c) for c in (BIG, SMALL)]
    encoded = build_features(gone[0], "enc", _encoder()[0])
    crashed = root / (kept[0].name + BUILDING)
    crashed.mkdir()
    (crashed / "rgb_static.npy").write_bytes(bytes(1000))
    older = root / f"{a.stem}-0123456789abcdef"  # the layout of cache version 1
    older.mkdir()
    (older / "meta.json").write_text(json.dumps({"version": 1, "frames": 20}))
    live = root / (kept[1].name + BUILDING)
    live.mkdir()
    notes = root / "notes"  # not a cache
    notes.mkdir()
    (notes / "todo.txt").write_text("mine")
    b.unlink()
    expected = {gone[0].folder: "its recording is gone", gone[1].folder: "its recording is gone",
                crashed: "left by a build that did not finish", older: "built by an older version of the app"}
    freed = sum(_bytes(f) for f in expected)
    lock = _locked(live)
    try:
        dry = prune_caches(folder, root, dry_run=True)
        assert {Path(e["folder"]): e["why"] for e in dry.removed} == expected and dry.freed_bytes == freed
        assert all(f.exists() for f in expected), "a dry run removes nothing"
        report = prune_caches(folder, root)
    finally:
        os.close(lock)
    assert {Path(e["folder"]): e["why"] for e in report.removed} == expected and report.freed_bytes == freed
    assert report.left_alone == [{"folder": str(live), "why": "being built by another process"}]
    assert sorted(root.iterdir()) == sorted([*kept, live, notes])
    assert not encoded.folder.exists(), "a gone recording's features go with its cache"


def test_cache_prune_command_reports_what_it_removed(folder, capsys):
    assert main(["cache", "build", "--recordings", str(folder), "--quiet", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["built"]) == 2
    _recordings(folder)[1].unlink()
    assert main(["cache", "prune", "--recordings", str(folder), "--dry-run"]) == 0
    out = capsys.readouterr()
    assert out.err.count("would remove") == 1 and "its recording is gone" in out.err
    assert main(["cache", "prune", "--recordings", str(folder), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert len(report["removed"]) == 1 and report["freed_bytes"] == report["removed"][0]["bytes"] > 0
    assert len(list((folder / ".cache").iterdir())) == 1
    assert main(["cache", "build", "--recordings", str(folder), "--dry-run"]) == 2
    assert "--dry-run is for cache prune" in capsys.readouterr().err


# ---------------------------------------------------------------- features
def test_features_are_the_encoders_output_per_frame_and_reused(folder):
    cache = build_cache(_recordings(folder)[0], folder / ".cache", BIG)
    encode, calls = _encoder()
    static = build_features(cache, "enc-a", encode, batch=8)
    n = cache.frames
    assert calls == [8] * (n // 8) + [n % 8] * (n % 8 > 0)
    assert static.array.dtype == np.float16 and static.array.shape == (n, 16) == (static.frames, static.dim)
    np.testing.assert_allclose(static.array, encode(np.asarray(cache["rgb_static"])), rtol=1e-3, atol=1e-3)
    calls.clear()
    again = build_features(cache, "enc-a", encode, batch=8)
    assert calls == [] and again.folder == static.folder
    np.testing.assert_array_equal(open_features(cache, "enc-a").array, static.array)
    other = build_features(cache, "enc-b", _encoder(seed=1)[0])
    assert other.folder != static.folder and not np.array_equal(other.array, static.array)
    np.testing.assert_array_equal(open_features(cache, "enc-a").array, static.array)
    gripper = build_features(cache, "enc-a", encode, batch=7, camera="gripper")
    np.testing.assert_allclose(gripper.array, encode(np.asarray(cache["rgb_gripper"])), rtol=1e-3, atol=1e-3)


def test_a_failed_feature_build_leaves_no_half_array(folder):
    cache = build_cache(_recordings(folder)[0], folder / ".cache", BIG)
    encode, calls = _encoder()

    def killed_in_the_second_batch(images):
        if calls:
            raise KeyboardInterrupt
        return encode(images)

    with pytest.raises(KeyboardInterrupt):
        build_features(cache, "enc", killed_in_the_second_batch, batch=8)
    assert list((cache.folder / "features").iterdir()) == []
    with pytest.raises(CacheError, match="not built yet"):
        open_features(cache, "enc")
    assert build_features(cache, "enc", encode, batch=8).frames == cache.frames


@pytest.mark.parametrize("bad, problem", [
    (lambda x: np.zeros(len(x)), "one row of D features"),
    (lambda x: np.zeros((len(x) + 1, 4)), "one row of D features"),
    (lambda x: np.zeros((len(x), 0)), "one row of D features"),
    (lambda x: np.full((len(x), 4 + (len(x) < 8)), 1.0), "one row of 4 features"),  # the last batch is wider
    (lambda x: np.full((len(x), 4), 1e6), "float16 cannot hold"),
    (lambda x: np.full((len(x), 4), np.nan), "float16 cannot hold"),
])
def test_bad_encoder_output_is_refused_and_leaves_nothing(folder, bad, problem):
    cache = build_cache(_recordings(folder)[0], folder / ".cache", BIG)
    assert cache.frames == FRAMES and FRAMES % 8, "the last batch is a short one"
    with pytest.raises(CacheError, match=problem):
        build_features(cache, "enc", bad, batch=8)
    assert list((cache.folder / "features").iterdir()) == []


def test_features_of_another_version_are_rebuilt_never_misread(folder, monkeypatch):
    cache = build_cache(_recordings(folder)[0], folder / ".cache", BIG)
    encode, calls = _encoder()
    build_features(cache, "enc", encode)
    monkeypatch.setattr(features, "FEATURES_VERSION", features.FEATURES_VERSION + 1)
    with pytest.raises(CacheError, match="version"):
        open_features(cache, "enc")
    calls.clear()
    rebuilt = build_features(cache, "enc", encode)
    assert calls == [cache.frames]
    assert json.loads((rebuilt.folder / "meta.json").read_text())["version"] == features.FEATURES_VERSION
    assert open_features(cache, "enc").folder == rebuilt.folder


def test_encoder_key_follows_the_checkpoints_contents(tmp_path):
    weights, config = tmp_path / "model.pt", tmp_path / "config.json"
    weights.write_bytes(b"weights")
    config.write_text('{"width": 16}')
    key = encoder_key(weights, config)
    moved = tmp_path / "elsewhere"
    moved.mkdir()
    assert encoder_key(shutil.copy(weights, moved), shutil.copy(config, moved)) == key
    config.write_text('{"width": 32}')
    assert encoder_key(weights, config) != key


def test_feature_arguments_are_checked(folder):
    cache = build_cache(_recordings(folder)[0], folder / ".cache", BIG)
    encode = _encoder()[0]
    for kwargs in ({"camera": "depth"}, {"batch": 0}):
        with pytest.raises(ValueError):
            build_features(cache, "enc", encode, **kwargs)
    for key in ("../escape", "", ".hidden", "a/b"):
        with pytest.raises(ValueError, match="encoder key"):
            open_features(cache, key)
