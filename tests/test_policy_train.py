"""Training the policy on real recordings (state and vision features), the run folder it leaves, the agent acting
with it in the real play table, what bad input says, and two DDP processes ending with the same weights."""

import io
import json
import os
import shutil

import numpy as np
import pytest
import torch
from helpers import free_port
from helpers.policy_data import TINY_POLICY, embeddings, synthetic_play

from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.config import FOLDERS
from hulc2_app.language import DEFAULT_MODEL, SentenceEncoder
from hulc2_app.policy.agent import PolicyAgent, PolicyError
from hulc2_app.policy.config import PolicyConfig, PolicyTrainConfig
from hulc2_app.policy.data import HELD_OUT, PolicyDataError, StoredFeatures, state_inputs, wording_key
from hulc2_app.policy.model import PolicyModel
from hulc2_app.policy.train import prepare_data, train_policy
from hulc2_app.record.cache import CacheConfig, build_cache, resize_image
from hulc2_app.record.features import CAMERAS, build_features
from hulc2_app.tasks.catalog import TASKS, get_task
from hulc2_app.tasks.episode import rollout
from hulc2_app.training.events import parse_event
from hulc2_app.training.run_folder import FILES

KEY = "downsample-4x4"
LIFT = get_task("lift_red_block_table")


def downsample(images: np.ndarray) -> np.ndarray:
    """A real, deterministic image encoder: the mean colour of each cell of a 4x4 grid, (N, 48) in [0, 1]."""
    n, h, w, _ = images.shape
    return images.reshape(n, 4, h // 4, 4, w // 4, 3).mean((2, 4)).reshape(n, -1) / 255.0


class LiveDownsample:
    """The same encoder on live frames: resized as the cache resized them first."""

    def __init__(self, key: str = KEY, sizes: CacheConfig = CacheConfig()) -> None:
        self._key, self.sizes = key, {"static": sizes.static_size, "gripper": sizes.gripper_size}

    def key(self, camera):
        return self._key

    def encode(self, camera, image):
        return downsample(resize_image(image, self.sizes[camera])[None])[0]


@pytest.fixture(scope="module")
def language():
    return SentenceEncoder(DEFAULT_MODEL)


@pytest.fixture(scope="module")
def folder(recorded, tmp_path_factory):
    """A copy of the recorded lift / place / press, plus two windows annotated with held-out paraphrases (one with
    its task, one without and typed differently), and the validation share that puts the press window in
    validation."""
    folder = tmp_path_factory.mktemp("policy") / "recordings"
    shutil.copytree(recorded[0], folder)
    store = AnnotationStore(FOLDERS.database_path(folder))
    (rid, row), = store.recordings().items()
    (_, lift_start, lift_end), press = recorded[4][0], recorded[4][2]
    store.add(rid, lift_start, lift_end, LIFT.eval[0], task=LIFT.name)
    store.add(rid, lift_start + 5, lift_end, TASKS["open_drawer"].eval[0].capitalize() + ".")
    return folder, 1 - press[1] / row["frames"] + 0.01


def _train_config(val_fraction, **changes):
    return PolicyTrainConfig(**{"epochs": 1, "language_batch": 4, "goal_batch": 4, "window_min": 8, "window_max": 16,
                                "val_windows": 16, "val_fraction": val_fraction, **changes})


@pytest.fixture(scope="module")
def state_run(folder, language, tmp_path_factory):
    recordings, val = folder
    out = tmp_path_factory.mktemp("runs") / "state"
    log = io.StringIO()
    best = train_policy(recordings, out, PolicyConfig(obs="state", **TINY_POLICY), _train_config(val), log=log,
                        language=language)
    return out, best, log.getvalue()


def test_held_out_paraphrases_never_reach_training_and_validation_uses_them(folder):
    recordings, val = folder
    data = prepare_data(recordings, PolicyConfig(obs="state"), _train_config(val))
    trained = {data.texts[i] for i in data.train.options[data.train.options >= 0]}
    assert trained and not {wording_key(t) for t in trained} & HELD_OUT
    assert LIFT.train[1] in trained, "a catalog window trains with any of its task's training paraphrases"
    assert len(data.train) == 2, "the lift window twice (once reworded), the untasked held-out one dropped"
    validating = {data.texts[i] for i in data.val.options[:, 0]}
    assert validating == {get_task("turn_on_red_light").eval[0]}
    # each Euler angle (3 of the TCP, 3 of each of 3 blocks) as its sine and cosine
    assert data.parts == (("robot_obs", 18), ("scene_obs", 35)) and data.inputs.shape[1] == 53


def test_state_inputs_are_continuous_where_an_euler_angle_wraps():
    near_pi = np.zeros((2, 15), np.float32)
    near_pi[:, 3] = (np.pi - 1e-3, -np.pi + 1e-3)  # the TCP's roll, on either side of the wrap
    near_pi[:, 0] = (0.1, 0.2)
    row = state_inputs("robot_obs", near_pi)
    assert row.shape == (2, 18) and np.allclose(row[:, 0], (0.1, 0.2))
    assert np.abs(row[0] - row[1]).max() < 0.11, "the two rolls, 2 mrad apart, look alike"


def test_a_state_policy_trains_on_real_recordings_and_leaves_its_run_folder(state_run):
    out, best, log = state_run
    assert all((out / name).is_file() for name in FILES)
    assert {"val_nll", "val_gripper_accuracy", "val_arm_error", "train_loss", "epoch", "elapsed_s"} <= best.keys()
    assert np.isfinite(best["val_nll"]) and 0 <= best["val_gripper_accuracy"] <= 1
    events = [e for e in map(parse_event, log.splitlines()) if e]
    assert events[-1]["event"] == "eval" and sum(e["event"] == "step" for e in events) == events[-1]["step"]
    saved = json.loads((out / "config.json").read_text())
    assert saved["model"]["obs"] == "state" and saved["language_model"] == DEFAULT_MODEL
    assert saved["features"] is None and saved["train_windows"] == 2 and saved["val_windows"] == 1


def test_the_policy_agent_acts_in_the_play_table(state_run, physics_env, language):
    physics_env.reset(seed=0)
    agent = PolicyAgent(state_run[0], language=language)
    actions = []
    result = rollout(physics_env, agent, LIFT, LIFT.eval[0], max_steps=8, on_step=lambda a, o, i: actions.append(a))
    assert result.reason in (None, "budget") and result.phase == "policy" and len(actions) == result.steps
    actions = np.array(actions)
    assert actions.shape[1] == 7 and np.all(np.abs(actions) <= 1) and set(actions[:, 6]) <= {-1.0, 1.0}
    assert agent.info() == {"phase": "policy", "instruction": LIFT.eval[0], "steps": result.steps, "replans": 1}


def test_a_vision_policy_trains_on_feature_arrays_and_acts_through_a_live_encoder(folder, language, render_env,
                                                                                  tmp_path):
    recordings, val = folder
    cache = build_cache(next(recordings.glob("*.mcap")), FOLDERS.cache_root(recordings))
    for camera in CAMERAS:
        build_features(cache, KEY, downsample, camera=camera)
    out = tmp_path / "vision"
    config = PolicyConfig(obs="vision", proprio=1, **TINY_POLICY)
    train_policy(recordings, out, config, _train_config(val), log=io.StringIO(),
                 features=StoredFeatures(dict.fromkeys(CAMERAS, KEY)), language=language)
    saved = json.loads((out / "config.json").read_text())
    assert saved["model"]["input_parts"] == [["static", 48], ["gripper", 48], ["robot_obs", 18]]
    assert saved["features"] == dict.fromkeys(CAMERAS, KEY)

    render_env.reset(seed=0)
    agent = PolicyAgent(out, encoder=LiveDownsample(), language=language)
    result = rollout(render_env, agent, LIFT, LIFT.eval[0], max_steps=3)
    assert result.reason in (None, "budget") and result.steps >= 1
    with pytest.raises(PolicyError, match="trained on static features of encoder downsample-4x4"):
        PolicyAgent(out, encoder=LiveDownsample("another"), language=language)
    blind = {k: v for k, v in render_env.observe().items() if not k.startswith(("rgb", "depth"))}
    with pytest.raises(PolicyError, match="has no images"):
        agent.act(blind)


@pytest.mark.parametrize("what, message", [
    ("features", "has no image features for this policy"),
    ("annotations", "no language annotations on these recordings"),
    ("folder", "there is no recordings folder"),
])
def test_bad_input_is_refused_with_what_to_do_and_nothing_written(folder, tmp_path, language, what, message):
    recordings, val = folder
    config = PolicyConfig(obs="state", **TINY_POLICY)
    features = None
    if what == "features":
        config, features = PolicyConfig(obs="vision", **TINY_POLICY), StoredFeatures(dict.fromkeys(CAMERAS, "never-built"))
    elif what == "annotations":
        recordings = tmp_path / "bare"
        recordings.mkdir()
        shutil.copy(next(folder[0].glob("*.mcap")), recordings)
    elif what == "folder":
        recordings = tmp_path / "missing"
    with pytest.raises(PolicyDataError, match=message):
        train_policy(recordings, tmp_path / "run", config, _train_config(val), log=io.StringIO(), features=features,
                     language=language)
    assert not (tmp_path / "run").exists()


def _ddp_rank(rank: int, port: int, folder) -> None:
    """One of two training processes, as torchrun would start it; saves its final weights."""
    os.environ.update(RANK=str(rank), WORLD_SIZE="2", LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    import hulc2_app.policy.train as training
    from hulc2_app.training.distributed import training_runtime

    built = []

    class Watched(training.PolicyModel):
        def __init__(self, config):
            super().__init__(config)
            built.append(self)

    training.PolicyModel = Watched
    with training_runtime("cpu") as runtime, open(folder / f"log{rank}", "w") as log:
        training.train(synthetic_play(), embeddings(), folder / "run", PolicyConfig(**TINY_POLICY),
                       PolicyTrainConfig(epochs=1, language_batch=8, goal_batch=8, window_min=8, window_max=16,
                                         val_windows=16), log=log, runtime=runtime)
    torch.save(built[0].state_dict(), folder / f"rank{rank}.pt")


def test_two_ddp_processes_train_on_their_halves_and_end_with_the_same_weights(tmp_path):
    torch.multiprocessing.spawn(_ddp_rank, args=(free_port(), tmp_path), nprocs=2, join=True)
    first, second = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1))
    for name in first:
        torch.testing.assert_close(first[name], second[name], rtol=0, atol=0, msg=name)
    torch.manual_seed(0)
    untrained = PolicyModel(PolicyConfig(**TINY_POLICY, input_parts=(("toy", 4),))).state_dict()
    assert not torch.equal(untrained["decoder.arm.weight"], first["decoder.arm.weight"]), "it trained"
    events = [parse_event(line) for line in (tmp_path / "log0").read_text().splitlines()]
    assert [e["event"] for e in events].count("step") == 90 and (tmp_path / "run" / "model.pt").is_file()
    assert (tmp_path / "log1").read_text() == "", "only rank 0 reports"
