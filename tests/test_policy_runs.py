"""Policy runs in a models folder shared with the affordance model and the gripper encoder: listed by kind, one
active per kind in models/active.json (choosing one keeps the other's), an unusable policy listed but refused,
and the active policy falling back to the newest usable one."""

import json
import os
import re
import shutil
from pathlib import Path

import pytest
from helpers.policy_data import tiny_policy

from hulc2_app.affordance.runs import active_run, list_runs, set_active
from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.policy.runs import active_policy, list_policies, set_active_policy
from hulc2_app.training.checkpoint import CheckpointError
from hulc2_app.ui.errors import UserError
from hulc2_app.ui.models import ModelsController

DEMOS = Path(__file__).parents[1] / "models"


@pytest.fixture(scope="module")
def policy_run(tmp_path_factory):
    return tiny_policy(tmp_path_factory.mktemp("policy") / "run")


def _models(tmp_path: Path, policy_run: Path, *policies: str) -> Path:
    """A models folder with the demo affordance model, the demo gripper encoder and copies of the policy run, the
    later ones newer."""
    models = tmp_path / "models"
    for demo in ("demo-affordance", "demo-gripper-encoder"):
        shutil.copytree(DEMOS / demo, models / demo)
    for age, name in enumerate(reversed(policies)):
        shutil.copytree(policy_run, models / name)
        stamp = 1_700_000_000 - 60 * age
        os.utime(models / name / "config.json", (stamp, stamp))
    return models


def _edit_config(folder: Path, **changes) -> None:
    config = folder / "config.json"
    config.write_text(json.dumps({**json.loads(config.read_text()), **changes}))


def test_each_kind_lists_its_own_runs_with_its_own_figures(tmp_path, policy_run):
    models = _models(tmp_path, policy_run, "older", "newer")
    assert [r.name for r in list_runs(models)] == ["demo-affordance"]
    policies = list_policies(models)
    assert [r.name for r in policies] == ["newer", "older"], "policies only, newest first"
    best = json.loads((policy_run / "metrics.json").read_text())
    assert policies[0].usable and policies[0].label == (f"newer  {best['val_nll']:.1f} nats  "
                                                        f"{100 * best['val_gripper_accuracy']:.0f}% gripper")
    assert policies[0].history and policies[0].history[-1] == best
    assert list_runs(models)[0].label.endswith(" cm") and " px  " in list_runs(models)[0].label
    controller = ModelsController(models, tmp_path / "recordings", AnnotationStore(tmp_path / "a.sqlite3"))
    assert [r.name for r in controller.runs("policy")] == ["newer", "older"]
    assert [r.name for r in controller.runs()] == ["demo-affordance"]
    (gripper,) = controller.runs("gripper_encoder")  # the third kind, listed and chosen the same way
    assert gripper.name == "demo-gripper-encoder" and gripper.usable and " cm to the nearest block" in gripper.label
    assert controller.active_run("gripper_encoder").name == "demo-gripper-encoder"


def test_choosing_a_policy_keeps_the_affordance_choice_in_active_json(tmp_path, policy_run):
    models = _models(tmp_path, policy_run, "older", "newer")
    set_active(models, "demo-affordance")
    set_active_policy(models, "older")
    assert json.loads((models / "active.json").read_text()) == {"affordance": "demo-affordance", "policy": "older"}
    assert active_policy(models).name == "older" and active_run(models).name == "demo-affordance"
    controller = ModelsController(models, tmp_path / "recordings", AnnotationStore(tmp_path / "a.sqlite3"))
    assert controller.active_run("policy").name == "older"
    controller.set_active_run("newer", "policy")
    assert controller.active_run("policy").name == "newer", "the cached listing sees active.json change"
    set_active(models, "demo-affordance")
    assert json.loads((models / "active.json").read_text()) == {"affordance": "demo-affordance", "policy": "newer"}
    with pytest.raises(CheckpointError, match="no run called 'demo-affordance' among the policy runs"):
        set_active_policy(models, "demo-affordance")
    with pytest.raises(UserError, match="no run called 'newer' among the affordance runs"):
        controller.set_active_run("newer")


@pytest.mark.parametrize("damage, message", [
    (lambda f: _edit_config(f, format_version=99), "written by another version .format 99"),
    (lambda f: (f / "model.pt").write_bytes((f / "model.pt").read_bytes()[:300]), "damaged, truncated"),
    (lambda f: _edit_config(f, model={**json.loads((f / "config.json").read_text())["model"], "decoder_hidden": 32}),
     "does not match its config.json"),
])
def test_an_unusable_policy_is_listed_as_such_and_cannot_be_chosen(tmp_path, policy_run, damage, message):
    models = _models(tmp_path, policy_run, "good", "bad")
    damage(models / "bad")
    bad = next(r for r in list_policies(models) if r.name == "bad")
    assert not bad.usable and bad.label == "bad  (unusable)" and re.search(message, bad.problem)
    set_active_policy(models, "good")
    with pytest.raises(CheckpointError, match=message):
        set_active_policy(models, "bad")
    controller = ModelsController(models, tmp_path / "recordings", AnnotationStore(tmp_path / "a.sqlite3"))
    with pytest.raises(UserError, match=message):
        controller.set_active_run("bad", "policy")
    assert json.loads((models / "active.json").read_text()) == {"policy": "good"}, "a refused choice changes nothing"


def test_a_new_run_does_not_take_over_from_a_better_one_unless_chosen(tmp_path, policy_run):
    models = _models(tmp_path, policy_run, "older", "newer")
    best = json.loads((models / "older" / "metrics.json").read_text())
    (models / "newer" / "metrics.json").write_text(json.dumps({**best, "val_nll": best["val_nll"] + 5.0}))
    assert active_policy(models).name == "older", "the newer run validates worse: the better one stays"
    set_active_policy(models, "newer")
    assert active_policy(models).name == "newer", "the user's choice"
    (models / "newer" / "metrics.json").unlink()  # never evaluated: behind every evaluated run
    (models / "active.json").unlink()
    assert active_policy(models).name == "older"


def test_the_active_policy_falls_back_to_the_newest_usable_one(tmp_path, policy_run):
    models = _models(tmp_path, policy_run, "oldest", "middle", "newest")
    _edit_config(models / "newest", format_version=99)  # newest, but unusable: skipped
    assert active_policy(models).name == "middle"
    set_active_policy(models, "oldest")
    assert active_policy(models).name == "oldest"
    (models / "oldest" / "model.pt").write_bytes(b"not weights")  # the chosen one broke after it was chosen
    assert active_policy(models).name == "middle"
    (models / "middle" / "model.pt").unlink()
    assert active_policy(models) is None
    assert active_run(models).name == "demo-affordance", "the affordance model's choice is another kind's"
