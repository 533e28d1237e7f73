"""Policy speed on this machine: training windows/s on cached features and the policy's step latency.

Run: python benchmarks/bench_policy.py [--steps 60] [--threads N]  (default sizes; medians; training runs on its
threads setting, one by default; --threads sets the inference's, one by default too)

Training is policy/train.py's train() as `train policy` runs it (one process, the device it would choose):
window draws, gathering from the in-memory feature rows, the model's losses, backward, Adam, a progress
line per step; windows/s counts both the language and the goal-image windows of each step, measured over
the steps after the first few (the run's set-up and its one validation excluded). Inputs are random
rows of realistic widths: state (robot_obs 15 + scene_obs 26) and vision (static 256 + gripper 128
features, float16 as the feature arrays hold them). Inference is PolicyModel.step on one frame: one GRU
cell, plus the plan proposal on every replan_every-th step (both are in the sample); on a busy machine two
threads made the 95th percentile 55-104 ms against 5 ms with one, hence one by default.
"""

from __future__ import annotations

import argparse
import io
import tempfile
import time

import numpy as np
import torch

from hulc2_app.policy.config import PolicyConfig, PolicyTrainConfig
from hulc2_app.policy.data import PolicyData, Split
from hulc2_app.policy.model import PolicyModel
from hulc2_app.policy.train import train
from hulc2_app.training.device import choose_device
from hulc2_app.training.events import parse_event

FRAMES = 20_000  # ~22 minutes of play at 15 Hz
SHAPES = {"state": ((("robot_obs", 15), ("scene_obs", 26)), np.float32),
          "vision": ((("static", 256), ("gripper", 128)), np.float16)}


def synthetic_data(parts: tuple[tuple[str, int], ...], dtype: type, frames: int = FRAMES, seed: int = 0) -> PolicyData:
    """Random rows and actions with language windows of 32-64 frames (auto-annotation's) over 1% of the frames."""
    rng = np.random.default_rng(seed)
    inputs = rng.normal(size=(frames, sum(w for _, w in parts))).astype(dtype)
    actions = np.clip(rng.normal(0, 0.5, (frames, 7)), -1, 1).astype(np.float32)
    actions[:, 6] = np.sign(actions[:, 6])

    def split(lo: int, hi: int, n: int) -> Split:
        first = rng.integers(lo, hi - 64, n)
        return Split(np.array([[lo, hi]]), first, first + rng.integers(31, 64, n), rng.integers(0, 8, (n, 3)),
                     np.full(n, 3), (None,) * n)

    cut = int(0.8 * frames)
    return PolicyData(inputs, actions, parts, ("bench",), np.array([0, frames]), tuple(f"t{i}" for i in range(8)),
                      split(0, cut, frames // 100), split(cut, frames, frames // 400))


def training_rate(obs: str, steps: int, device: torch.device) -> tuple[float, float, float]:
    """(windows/s, share of a core the process had meanwhile, parameters in millions) of train() at the default
    settings. On a shared machine windows/s over the share is what an idle core would give."""
    parts, dtype = SHAPES[obs]
    data = synthetic_data(parts, dtype)
    config = PolicyConfig(obs=obs)
    train_config = PolicyTrainConfig(epochs=1, eval_every_steps=10**6, val_windows=64, device=device.type)
    embeddings = np.random.default_rng(1).normal(size=(len(data.texts), 384)).astype(np.float32)
    log = io.StringIO()
    with tempfile.TemporaryDirectory() as out:
        wall, cpu = time.perf_counter(), time.process_time()
        _run(data, embeddings, out, config, train_config, log, steps)
        share = (time.process_time() - cpu) / (time.perf_counter() - wall) / max(train_config.threads, 1)
    events = [e for e in map(parse_event, log.getvalue().splitlines()) if e and e["event"] == "step"]
    warm = events[3:]
    seconds = warm[-1]["elapsed_s"] - warm[0]["elapsed_s"]
    windows = (len(warm) - 1) * (train_config.language_batch + train_config.goal_batch)
    params = sum(p.numel() for p in PolicyModel(PolicyConfig(obs=obs, input_parts=parts)).parameters()) / 1e6
    return windows / seconds, share, params


def _run(data: PolicyData, embeddings: np.ndarray, out: str, config: PolicyConfig, train_config: PolicyTrainConfig,
         log: io.StringIO, steps: int) -> None:
    """train() cut short after `steps` steps: the data's play shortened so an epoch is that long."""
    play = data.train.play.copy()
    play[0, 1] = play[0, 0] + steps * train_config.goal_batch
    short = Split(play, data.train.first, data.train.last, data.train.options, data.train.option_count, data.train.tasks)
    train(PolicyData(data.inputs, data.actions, data.parts, data.recording_ids, data.offsets, data.texts, short,
                     data.val), embeddings, out, config, train_config, log=log)


def step_latency(obs: str, steps: int = 300) -> tuple[float, float]:
    """Median and 95th percentile ms of PolicyModel.step (batch 1, the CPU)."""
    parts, _ = SHAPES[obs]
    model = PolicyModel(PolicyConfig(obs=obs, input_parts=parts)).eval()
    model.reset(seed=0)
    goal = model.encode_language(np.zeros(384, np.float32))
    frame = np.random.default_rng(0).normal(size=sum(w for _, w in parts)).astype(np.float32)
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        model.step(frame, goal)
        times.append(time.perf_counter() - start)
    return float(np.median(times[10:])) * 1e3, float(np.percentile(times[10:], 95)) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=60, help="training steps per observation kind")
    parser.add_argument("--threads", type=int, default=1, help="torch threads at inference (0: torch's choice)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    device = choose_device()
    print(f"{device}, {torch.get_num_threads()} threads")
    for obs in ("state", "vision"):
        rate, share, params = training_rate(obs, args.steps, device)
        median, p95 = step_latency(obs)
        print(f"{obs}: {params:.2f} M parameters, training {rate:.0f} windows/s (32 language + 32 goal windows of "
              f"16-32 frames a step; the process had {share:.2f} of a core: {rate / share:.0f} a core-second), "
              f"step {median:.2f} ms (95%: {p95:.1f} ms)")
    # Feature extraction (frames/s of the frozen encoders, policy/encoders.py; target >= 500) goes here.


if __name__ == "__main__":
    main()
