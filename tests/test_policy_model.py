"""The HULC policy on synthetic play: it learns what only the instruction tells, the window sampler draws what it
should, and a checkpoint acts the same after reloading (or is refused with a message)."""

import io
import json
import pickle

import numpy as np
import pytest
import torch
from helpers.policy_data import LENGTH, TINY_POLICY, embeddings, synthetic_play

from hulc2_app.errors import Hulc2Error
from hulc2_app.policy.checkpoint import FORMAT_VERSION, load_policy
from hulc2_app.policy.config import PolicyConfig, PolicyTrainConfig, policy_configs
from hulc2_app.policy.model import PolicyModel, logistic_mixture_nll
from hulc2_app.policy.train import train
from hulc2_app.policy.windows import GOAL_IMAGE, frame_rows, gather, goal_windows, language_windows
from hulc2_app.training.checkpoint import CheckpointError
from hulc2_app.training.events import parse_event
from hulc2_app.training.settings import ConfigError


def _move(position: float, action: np.ndarray) -> float:
    return position + 0.05 * float(action[0])


def follows(act, embeddings: np.ndarray, steps: int = 20) -> float:
    """Share of closed-loop steps whose x direction and gripper are the instruction's (act(inputs, text) -> action)."""
    right = 0
    for text, sign in ((0, 1.0), (1, -1.0)):
        position = 0.0
        for t in range(steps):
            action = act(np.array([position, t / LENGTH, 0.0, 0.0], np.float32), text)
            right += np.sign(action[0]) == sign and action[6] == sign
            position = _move(position, action)
    return right / (2 * steps)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny policy trained a few epochs on the synthetic play; its run folder and progress lines."""
    out = tmp_path_factory.mktemp("policy") / "run"
    log = io.StringIO()
    config = PolicyTrainConfig(epochs=4, language_batch=16, goal_batch=16, window_min=8, window_max=16, lr=1e-3,
                               eval_every_steps=60, val_windows=64)
    best = train(synthetic_play(), embeddings(), out, PolicyConfig(**TINY_POLICY), config, log=log)
    return out, best, log.getvalue()


def test_the_policy_learns_what_only_the_instruction_says_and_a_constant_policy_cannot(trained):
    out, best, _ = trained
    model, _ = load_policy(out)
    vectors = embeddings()

    def policy(inputs, text):
        if model.steps == 0 or policy.text != text:
            model.reset(seed=0)
            policy.goal, policy.text = model.encode_language(vectors[text]), text
        return model.step(inputs, policy.goal)

    policy.text = None
    assert follows(policy, vectors) >= 0.95
    constant = synthetic_play().actions.mean(0)  # the best any policy deaf to the words can do on average
    assert follows(lambda inputs, text: constant, vectors) <= 0.5
    assert best["val_gripper_accuracy"] >= 0.95 and best["val_arm_error"] < 0.1


def test_training_reports_progress_and_keeps_the_best_validation(trained):
    out, best, log = trained
    events = [e for e in map(parse_event, log.splitlines()) if e]
    steps, evals = [e for e in events if e["event"] == "step"], [e for e in events if e["event"] == "eval"]
    assert steps[-1]["step"] == steps[-1]["total"] == 4 * 45 and steps[-1]["progress"] == pytest.approx(1.0), \
        "an epoch: goal windows of 16 starting once at each of the 720 training frames"
    assert {"loss", "arm_nll", "gripper_loss", "kl", "clip_loss", "lr"} <= steps[0].keys()
    assert [e["step"] for e in evals] == [60, 120, 180] and evals[-1]["val_nll"] < evals[0]["val_nll"]
    assert best["val_nll"] == min(e["val_nll"] for e in evals)
    saved = json.loads((out / "config.json").read_text())
    assert saved["kind"] == "policy" and saved["format_version"] == FORMAT_VERSION and saved["train"]["seed"] == 0
    assert saved["model"]["input_parts"] == [["toy", 4]] and saved["processes"] == 1
    assert json.loads((out / "metrics.json").read_text())["val_nll"] == best["val_nll"]


def test_language_windows_lie_inside_their_annotation_and_half_end_with_it():
    data = synthetic_play()
    rng = np.random.default_rng(0)
    batch = language_windows(data.train, 4000, 8, 16, 0.5, rng)
    assert batch.length.min() == 8 and batch.length.max() == 16
    window = (batch.start - data.train.first[0]) // LENGTH  # the synthetic annotations tile the play
    first = data.train.first[np.searchsorted(data.train.first, batch.start, side="right") - 1]
    assert np.all(batch.start >= first) and np.all(batch.start + batch.length <= first + LENGTH)
    assert 0.5 <= np.mean(batch.start + batch.length == first + LENGTH) <= 0.6, "half end where the task does"
    assert np.all(batch.text == window % 2), "each window worded by its own annotation"
    capped = language_windows(data.train, 100, 30, 40, 0.5, rng)
    assert np.all(capped.length == LENGTH), "clipped to the annotation"


def test_goal_windows_cover_all_play_and_their_goal_is_the_last_frame():
    data = synthetic_play()
    batch = goal_windows(data.train, 3000, 8, 16, np.random.default_rng(0))
    assert np.all(batch.text == GOAL_IMAGE) and batch.length.min() == 8 and batch.length.max() == 16
    episode = batch.start // LENGTH
    assert np.all((batch.start + batch.length - 1) // LENGTH == episode), "never across two recordings' play"
    assert set(np.unique(episode)) == set(range(30)), "every training recording's play"
    arrays = gather(data, batch, 16)
    last = data.inputs[batch.start + batch.length - 1]
    np.testing.assert_array_equal(arrays["inputs"][:, -1], last)


def test_padding_repeats_the_last_frame_with_a_hold_action():
    data = synthetic_play()
    batch = language_windows(data.train, 50, 8, 16, 0.5, np.random.default_rng(3))
    arrays = gather(data, batch, 16)
    rows, mask = frame_rows(batch, 16)
    for i in np.flatnonzero(batch.length < 16)[:5]:
        n = batch.length[i]
        assert mask[i, :n].all() and not mask[i, n:].any()
        np.testing.assert_array_equal(arrays["inputs"][i, n:], np.repeat(arrays["inputs"][i, n - 1:n], 16 - n, 0))
        np.testing.assert_array_equal(arrays["actions"][i, :n], data.actions[batch.start[i]:batch.start[i] + n])
        assert np.all(arrays["actions"][i, n:, :6] == 0), "no arm motion"
        assert np.all(arrays["actions"][i, n:, 6] == data.actions[batch.start[i] + n - 1, 6]), "the same gripper"


def test_the_logistic_mixture_prefers_the_recorded_action():
    actions = torch.tensor([[-1.0, -0.3, 0.0, 0.5, 1.0, 0.2]])
    near = logistic_mixture_nll(actions, torch.zeros(1, 6, 2), actions.unsqueeze(-1).repeat(1, 1, 2),
                                torch.full((1, 6, 2), -4.0), 256)
    far = logistic_mixture_nll(actions, torch.zeros(1, 6, 2), torch.zeros(1, 6, 2) + 0.9 - actions.unsqueeze(-1),
                               torch.full((1, 6, 2), -4.0), 256)
    assert torch.all(near < far) and torch.all(torch.isfinite(near))


def test_acting_replans_every_few_steps_and_carries_the_decoder_state():
    model = PolicyModel(PolicyConfig(**TINY_POLICY, replan_every=5, input_parts=(("toy", 4),))).eval()
    model.reset(seed=1)
    goal = model.encode_language(embeddings()[0])
    actions = np.array([model.step(np.zeros(4, np.float32), goal) for _ in range(12)])
    assert model.steps == 12 and model.replans == 3
    assert actions.shape == (12, 7) and np.all(np.abs(actions) <= 1) and set(actions[:, 6]) <= {-1.0, 1.0}
    assert not np.allclose(actions[0], actions[1]), "the GRU state moves on between steps of the same frame"
    model.reset(seed=1)
    np.testing.assert_array_equal(model.step(np.zeros(4, np.float32), goal), actions[0])


def test_a_checkpoint_acts_the_same_after_reloading(trained, tmp_path):
    out = trained[0]
    runs = []
    for mode in ("mode", "sample"):
        model, _ = load_policy(out, action_mode=mode)
        again, _ = load_policy(out, action_mode=mode)
        for m in (model, again):
            m.reset(seed=7)
        goal = model.encode_language(embeddings()[1])
        frames = np.random.default_rng(0).normal(size=(10, 4)).astype(np.float32)
        first = [model.step(f, goal) for f in frames]
        runs.append(first)
        np.testing.assert_array_equal(first, [again.step(f, goal) for f in frames])
    assert not np.array_equal(runs[0], runs[1]), "sampling differs from the most likely action"


def _copy_run(out, tmp_path, name):
    folder = tmp_path / name
    folder.mkdir()
    for f in ("config.json", "model.pt"):
        (folder / f).write_bytes((out / f).read_bytes())
    return folder


@pytest.mark.parametrize("damage, message", [
    (lambda f: (f / "model.pt").unlink(), "is not a policy checkpoint"),
    (lambda f: (f / "config.json").write_text("{"), "not valid JSON"),
    (lambda f: (f / "config.json").write_text(json.dumps({**json.loads((f / "config.json").read_text()),
                                                          "format_version": 99})), "another version .format 99"),
    (lambda f: (f / "config.json").write_text(json.dumps({**json.loads((f / "config.json").read_text()),
                                                          "kind": "affordance"})), "not a policy"),
    (lambda f: (f / "model.pt").write_bytes((f / "model.pt").read_bytes()[:500]), "damaged, truncated"),
    (lambda f: (f / "model.pt").write_bytes(pickle.dumps(print)), "damaged|may contain code"),
    (lambda f: (f / "config.json").write_text(json.dumps({**json.loads((f / "config.json").read_text()),
                                                          "model": {**TINY_POLICY, "decoder_hidden": 32,
                                                                    "input_parts": [["toy", 4]]}})), "does not match"),
    (lambda f: (f / "config.json").write_text(json.dumps({**json.loads((f / "config.json").read_text()),
                                                          "model": {"width": 3}})), "cannot build"),
])
def test_a_damaged_or_foreign_checkpoint_is_refused_with_what_to_do(trained, tmp_path, damage, message):
    folder = _copy_run(trained[0], tmp_path, "copy")
    damage(folder)
    with pytest.raises(CheckpointError, match=message) as refused:
        load_policy(folder)
    assert isinstance(refused.value, Hulc2Error)


@pytest.mark.parametrize("values, message", [
    ({"obs": "touch"}, "obs must be one of vision, state"),
    ({"window_min": 40}, r"window min \(40\) must be at most window max \(32\)"),
    ({"d_model": 100, "heads": 8}, "must be a multiple of the heads"),
    ({"lr": float("nan")}, "lr must be"),
    ({"minutes": 0.0}, "minutes must be a finite number above 0"),
    ({"proprio": 2}, "proprio must be one of 0, 1"),
    ({"colour": 1}, "no such setting: colour"),
])
def test_settings_out_of_range_are_refused_by_name(values, message):
    with pytest.raises(ConfigError, match=message) as refused:
        policy_configs(values)
    assert "--" not in str(refused.value)
