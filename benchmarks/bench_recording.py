"""Recording speed and size, collection throughput, and the dataset cache against MCAP decoding.

Run: python benchmarks/bench_recording.py  (all figures measured in this one run)
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from hulc2_app.record.cache import CacheConfig, build_cache, resize_image  # noqa: E402
from hulc2_app.record.collect import collect  # noqa: E402
from hulc2_app.record.reader import Recording  # noqa: E402
from hulc2_app.record.session import EnvRecording  # noqa: E402
from hulc2_app.record.summary import inspect
from hulc2_app.sim.env import PlayTableEnv  # noqa: E402
from hulc2_app.tasks.play import scripted_play  # noqa: E402

STEPS = 1800  # two recorded minutes


def record(folder: Path) -> tuple[Path, dict]:
    env = PlayTableEnv()
    session = EnvRecording(env, folder, source="scripted", seed=0)
    write_ms = []

    def on_step(action, obs, info):
        start = time.perf_counter()
        session.step(action, obs, info)
        write_ms.append((time.perf_counter() - start) * 1e3)

    started = time.perf_counter()
    report = scripted_play(env, STEPS, 0, on_step=on_step, on_reset=session.start)
    seconds = time.perf_counter() - started
    frames = session.recorder.frames
    path = session.close()
    minutes = frames / env.config.control_hz / 60
    return path, {
        "steps": report.steps, "frames": frames, "dropped": report.steps - frames,
        "write_ms_median": float(np.median(write_ms)), "write_ms_p99": float(np.percentile(write_ms, 99)),
        "steps_per_s": report.steps / seconds, "mb_per_minute": path.stat().st_size / 1e6 / minutes,
    }


def cache_vs_mcap(path: Path, cache_root: Path) -> dict:
    config = CacheConfig()
    cached = build_cache(path, cache_root, config)
    rng = np.random.default_rng(0)
    batch, length = 64, 32

    def from_cache():
        cached.sample_windows(rng, batch, length, names=("rgb_static", "rgb_gripper", "rel", "robot_obs"))

    def from_mcap(rec: Recording):
        for start in rng.integers(0, len(rec) - length + 1, size=batch):
            for frame in rec.iter_frames(int(start), int(start) + length):
                resize_image(frame["rgb_static"], config.static_size)

    cache_s = []
    for _ in range(30):
        t = time.perf_counter()
        from_cache()
        cache_s.append(time.perf_counter() - t)
    mcap_s = []
    with Recording(path) as rec:
        for _ in range(3):
            t = time.perf_counter()
            from_mcap(rec)
            mcap_s.append(time.perf_counter() - t)
    return {"cache_batch_ms": float(np.median(cache_s) * 1e3), "mcap_batch_ms": float(np.median(mcap_s) * 1e3),
            "speedup": float(np.median(mcap_s) / np.median(cache_s))}


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path, rec = record(tmp / "one")
        assert inspect(path, verify=True).frames == rec["frames"]
        print(f"recording with both cameras: {rec['frames']} frames for {rec['steps']} steps, {rec['dropped']} dropped")
        print(f"  write per frame: median {rec['write_ms_median']:.2f} ms, p99 {rec['write_ms_p99']:.2f} ms "
              f"(budget at 15 Hz: 66.7 ms)")
        print(f"  scripted play + recording: {rec['steps_per_s']:.1f} steps/s ({rec['steps_per_s'] / 15:.1f}x real time)")
        print(f"  size: {rec['mb_per_minute']:.2f} MB per recorded minute")
        report = collect(2.0, 2, tmp / "two", seed=0, show_progress=False)
        stats = report.to_dict(15.0)
        print(f"collect, 2 workers, 2 simulated minutes: {stats['real_time_factor']:.1f}x real time "
              f"({stats['wall_seconds']:.1f} s, process start-up included)")
        c = cache_vs_mcap(path, tmp / "cache")
        print(f"64 windows x 32 frames: cache {c['cache_batch_ms']:.1f} ms, MCAP decode {c['mcap_batch_ms']:.0f} ms "
              f"-> {c['speedup']:.0f}x faster")


if __name__ == "__main__":
    main()
