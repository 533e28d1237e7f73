"""The training runtime any model uses: device and seeding, schedule and budget, progress lines, the run
folder, and the DDP hooks (a one-process gloo group; no GPU here)."""

import io
import json
import os
import random
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from hulc2_app.errors import Hulc2Error
from hulc2_app.training.device import DeviceError, choose_device, seed_everything
from hulc2_app.training.distributed import Runtime, training_runtime
from hulc2_app.training.events import EventLog, parse_event
from hulc2_app.training.run_folder import RunFolder, read_history, read_json, write_json
from hulc2_app.training.schedule import Budget, cosine_lr


def test_cuda_is_chosen_when_present_and_the_cpu_otherwise(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert choose_device() == torch.device("cuda", 0)
    assert choose_device("auto", local_rank=1) == torch.device("cuda", 1), "one GPU per process under torchrun"
    assert choose_device("cpu") == torch.device("cpu"), "the override wins"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert choose_device() == torch.device("cpu")
    with pytest.raises(DeviceError, match="no GPU") as refused:
        choose_device("cuda")
    assert isinstance(refused.value, Hulc2Error)
    with pytest.raises(DeviceError, match="choose one of auto, cpu, cuda"):
        choose_device("tpu")


def test_seeding_repeats_python_numpy_and_torch():
    def draws():
        return random.random(), float(np.random.rand()), float(torch.rand(1))

    seed_everything(3)
    first = draws()
    seed_everything(3)
    assert draws() == first
    seed_everything(4)
    assert draws() != first


def test_learning_rate_decays_from_the_peak_to_the_floor():
    rates = [cosine_lr(1e-3, 0.1, p) for p in np.linspace(0, 1, 11)]
    assert rates[0] == pytest.approx(1e-3) and rates[-1] == pytest.approx(1e-4)
    assert all(a > b for a, b in zip(rates[:-1], rates[1:], strict=True))
    assert cosine_lr(1e-3, 0.1, 2.0) == pytest.approx(1e-4) and cosine_lr(1e-3, 0.1, -1.0) == pytest.approx(1e-3)


def test_progress_counts_steps_or_the_time_budget_whichever_is_further():
    now = [100.0]
    steps = Budget(100, None, clock=lambda: now[0])
    timed = Budget(100, 1.0, clock=lambda: now[0])  # one minute
    now[0] += 30.0
    assert steps.progress(50) == 0.5 and steps.elapsed_s == 30.0
    assert timed.progress(10) == 0.5 and timed.progress(80) == 0.8
    assert not steps.would_overrun(1e9), "no budget, no overrun"
    assert not timed.would_overrun(29.0) and timed.would_overrun(31.0)


def test_progress_lines_written_are_the_ones_read_back():
    stream = io.StringIO()
    log = EventLog(stream)
    log.step(3, 10, 1, 0.3, 1.5, loss=0.7, heatmap_loss=2.0)
    log.evaluation({"epoch": 1, "train_loss": 0.7, "val_pixel_error": 4.0})
    step, evaluation = (parse_event(line) for line in stream.getvalue().splitlines())
    assert step == {"event": "step", "step": 3, "total": 10, "epoch": 1, "loss": 0.7, "heatmap_loss": 2.0,
                    "elapsed_s": 1.5, "progress": 0.3}
    assert evaluation["event"] == "eval" and evaluation["val_pixel_error"] == 4.0
    for text in ("skipped a.mcap (damaged)", '{"loss": 1.0}', "[1, 2]", '{"event": "other"}', ""):
        assert parse_event(text) is None, text
    silent = EventLog(None)  # ranks other than 0
    silent.step(1, 1, 1, 1.0, 0.0, loss=1.0)


_WRITER = """
import sys
from hulc2_app.training.run_folder import write_json
n = 0
print("ready", flush=True)
while True:
    n += 1
    write_json(sys.argv[1], {"n": n, "payload": [n] * 200000})
"""


def test_a_file_written_atomically_survives_a_kill_mid_write(tmp_path):
    path = tmp_path / "metrics.json"
    writer = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert writer.stdout.readline() == "ready\n"
        deadline = time.time() + 60
        while read_json(path) is None or read_json(path)["n"] < 3:  # a few whole writes, then kill it in one
            assert time.time() < deadline, "the writer never finished a file"
            time.sleep(0.05)
        time.sleep(0.137)
    finally:
        writer.send_signal(signal.SIGKILL)
        writer.wait()
    value = json.loads(path.read_text())  # whole: the last finished version, never a half-written one
    assert value["n"] >= 3 and value["payload"] == [value["n"]] * 200000


def test_the_run_folder_keeps_its_history_and_the_best_evaluation(tmp_path):
    run = RunFolder(tmp_path / "run")
    run.write_config({"seed": 7})
    saved = []
    for epoch, score in ((1, 3.0), (2, 2.0)):
        metrics = {"epoch": epoch, "score": score}
        run.add_evaluation(metrics)
        assert read_history(run.path / "metrics.jsonl")[-1] == metrics, "flushed as it comes"
        run.keep(metrics, lambda path: (saved.append(path), path.write_bytes(b"w")))
    run.close()
    assert read_json(run.path / "config.json") == {"seed": 7} and read_json(run.path / "metrics.json")["epoch"] == 2
    assert saved == [run.weights] * 2 and not list(run.path.glob("*.tmp"))
    with open(run.path / "metrics.jsonl", "a") as f:
        f.write('{"epoch": 3, "sco')  # a crash mid-line ends the history there
    assert [m["epoch"] for m in read_history(run.path / "metrics.jsonl")] == [1, 2]
    write_json(tmp_path / "list.json", [1, 2])
    assert read_json(tmp_path / "list.json") is None and read_json(tmp_path / "missing.json") is None


def test_one_process_runtime_changes_nothing(monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    with training_runtime("cpu") as runtime:
        assert runtime == Runtime(torch.device("cpu")) and runtime.is_main and not runtime.distributed
        module = torch.nn.Linear(2, 2)
        assert runtime.wrap(module) is module
        order = np.array([3, 1, 2])
        assert runtime.shared(order) is order and runtime.agree(True) and not runtime.agree(False)
        assert list(np.arange(5)[runtime.rows()]) == [0, 1, 2, 3, 4]
        with runtime.main_first():
            pass
    assert not torch.distributed.is_initialized()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_under_torchrun_a_process_joins_a_gloo_group_and_ddp_averages_the_step(monkeypatch):
    """WORLD_SIZE=1 as torchrun sets it: the group is up (gloo on the CPU), the training pass is wrapped in
    DDP, and a DDP step changes the weights exactly as a plain step does."""
    from hulc2_app.affordance.config import AffordanceConfig, TrainConfig
    from hulc2_app.affordance.model import AffordanceNet
    from hulc2_app.affordance.train import TrainingPass, train_step

    for name, value in (("RANK", "0"), ("WORLD_SIZE", "1"), ("LOCAL_RANK", "0"), ("MASTER_ADDR", "127.0.0.1"),
                        ("MASTER_PORT", str(_free_port()))):
        monkeypatch.setenv(name, value)
    config = TrainConfig(model=AffordanceConfig(image_size=64, width=8))
    torch.manual_seed(0)
    plain, wrapped = AffordanceNet(config.model), AffordanceNet(config.model)
    wrapped.load_state_dict(plain.state_dict())
    image, language = torch.rand(4, 3, 64, 64), torch.randn(4, 384)
    uv, depth, rows, other = torch.rand(4, 2) * 64, torch.randn(4), np.array([0, 2]), torch.randn(2, 384)
    with training_runtime("cpu") as runtime:
        assert runtime.distributed and runtime.world_size == 1 and runtime.is_main
        assert torch.distributed.get_backend() == "gloo"
        step_model = runtime.wrap(TrainingPass(wrapped))
        assert isinstance(step_model, torch.nn.parallel.DistributedDataParallel)
        losses = [train_step(model, torch.optim.Adam(inner.parameters(), lr=1e-3), config, image, language, uv, depth,
                             uv, rows, other) for model, inner in ((step_model, wrapped), (TrainingPass(plain), plain))]
        assert runtime.shared(np.array([5, 4, 3])).tolist() == [5, 4, 3] and runtime.agree(True)
        with runtime.main_first():
            pass
    assert not torch.distributed.is_initialized(), "the group is left after the block"
    assert losses[0] == pytest.approx(losses[1])
    for a, b in zip(wrapped.state_dict().values(), plain.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)


def test_only_rank_0_writes_the_run_folder_and_the_progress_lines(tmp_path):
    """A second process's training: its half of each batch, no validation, nothing written."""
    from hulc2_app.affordance.config import AffordanceConfig, TrainConfig
    from hulc2_app.affordance.dataset import AffordanceData, Samples
    from hulc2_app.affordance.train import train

    n = 8
    frames = np.random.default_rng(0).integers(0, 255, (n, 64, 64, 3), dtype=np.uint8)
    part = Samples(np.zeros(n, int), np.arange(n), np.full((n, 2), 100.0, np.float32), np.ones(n, np.float32),
                   ["open the drawer"] * n, np.arange(n), [("open the drawer",)] * n, -np.ones(n, np.float32),
                   np.zeros(n, np.float32), np.zeros((n, 3), np.float32), np.zeros((n, 3)))
    data = AffordanceData([{"rgb_static": frames}], ["toy"], part, part, 64)
    config = TrainConfig(epochs=2, batch_size=4, model=AffordanceConfig(image_size=64, width=8))
    embeddings = {"open the drawer": np.zeros(384, np.float32)}
    log = io.StringIO()
    second = Runtime(torch.device("cpu"), rank=1, world_size=2)
    assert train(data, embeddings, tmp_path / "rank1", config, "toy", log=log, runtime=second) == {}
    assert not (tmp_path / "rank1").exists() and log.getvalue() == ""
    best = train(data, embeddings, tmp_path / "rank0", config, "toy", log=log)
    assert best["epoch"] in (1, 2) and (tmp_path / "rank0" / "model.pt").exists()
    assert [parse_event(line)["event"] for line in log.getvalue().splitlines()].count("step") == 4
    saved = json.loads((tmp_path / "rank0" / "config.json").read_text())
    assert saved["train"]["seed"] == 0 and saved["device"] == "cpu" and saved["processes"] == 1


def test_the_training_runtime_imports_no_torch_for_the_settings():
    """The command line and the Train tab read the settings without loading torch (seconds)."""
    code = ("import sys; import hulc2_app.affordance.config, hulc2_app.training.settings, hulc2_app.training.device;"
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": ""})
    assert out.stdout.strip() == "False"
