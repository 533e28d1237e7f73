"""The Agent tab's server side on the live sim (real MuJoCo at 15 Hz, the demo checkpoints): instructions
judged by a catalog task, agents acting instead of teleop and handing back, chains, verdicts, recordings."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_for

from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.language import MAX_INSTRUCTION
from hulc2_app.record.reader import Recording
from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.chains import sample_chains
from hulc2_app.tasks.start_states import sample_start
from hulc2_app.ui.agent import AgentController
from hulc2_app.ui.agent_tab import chain_table, models_text, status_text
from hulc2_app.ui.controller import AppController, UserError
from hulc2_app.ui.judge import TaskJudge
from hulc2_app.ui.models import ModelsController

DEMOS = Path(__file__).parents[1] / "models"
CHAIN_SEED = 1  # the expert's first two subtasks take ~70 steps (~5 s)


def _copy_demos(models: Path, *names: str) -> Path:
    for name in names:
        shutil.copytree(DEMOS / name, models / name)
    return models


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    folder = tmp_path_factory.mktemp("agent-tab")
    models = _copy_demos(folder / "models", "demo-affordance", "demo-gripper-encoder", "demo-policy")
    controller = AppController(folder / "recordings", models=models)
    controller.start()
    yield controller
    controller.close()


def _start_state(app, task, seed=0):
    """The scene reset to a seeded start state of the task, teleop holding the arm where it is."""
    loop = app.teleop.loop

    def apply(env):
        loop.obs = env.reset(scene=sample_start(task, np.random.default_rng(seed)))
        loop.sync_goal_to_target()
        loop.gripper = 1.0

    loop.call(apply)


def _finished(agent: AgentController, timeout=30.0) -> dict:
    wait_for(lambda: not agent.running, timeout, what="the run to end")
    return agent.status()


def test_the_expert_does_a_task_and_the_oracle_says_so(app):
    agent = app.agent
    agent.set_kind("expert")
    task = get_task("turn_on_red_light")
    _start_state(app, task)
    judged = agent.run(task.train[0])
    assert (judged.task, judged.how) == (task.name, "catalog")
    status = _finished(agent)
    assert status["models"] == {} and status["phase"] == "scripted"
    assert status["verdict"]["success"] and status["verdict"]["text"].startswith("success: the oracle saw turn_on_red_light")
    assert 0 < status["steps"] < status["budget"] and status["approach_steps"] == 0
    assert app.teleop.loop.source_name == "teleop"
    text = status_text(status)
    assert "</span> **success: the oracle saw" in text and "judged by the oracle as `turn_on_red_light`" in text


def test_hulc2_approaches_then_hands_over_to_the_policy_and_records_the_run(app):
    agent = app.agent
    agent.set_kind("hulc2")
    assert agent.status()["models"] == {"affordance": "demo-affordance", "policy": "demo-policy"}
    task = get_task("lift_red_block_table")
    _start_state(app, task)
    agent.max_steps = 6
    phases, watching = [], [True]
    app.teleop.loop.add_listener(lambda env, obs, info: watching and phases.append(agent.status()["phase"]))
    try:
        agent.run(task.eval[0], record=True)
        status = _finished(agent)
    finally:
        agent.max_steps = None
        watching.clear()
    seen = [p for i, p in enumerate(phases) if p in ("approach", "policy") and (i == 0 or phases[i - 1] != p)]
    assert seen == ["approach", "policy"], phases
    assert (status["steps"], status["budget"], status["verdict"]["reason"]) == (6, 6, "budget")
    assert status["approach_steps"] > 5
    prediction = status["prediction"]
    assert prediction["distance_px"] > 15 and prediction["sigma"] > 0 and len(prediction["world"]) == 3
    shown = agent.prediction()
    assert shown is not None and shown[0].heatmap.shape == (200, 200)
    assert "phase **policy** · step 6 / 6" in status_text(status) and "px from the TCP" in status_text(status)

    saved = Path(wait_for(lambda: agent.status()["recording"]["saved"], what="the saved recording"))
    with Recording(saved) as rec:
        assert rec.metadata["source"] == "agent" and len(rec) == status["steps"] + status["approach_steps"]
        events = rec.events()
        rec_id = rec.recording_id
    kinds = [e["kind"] for e in events]
    assert kinds[:2] == ["instruction", "affordance"] and kinds[-1] == "task"
    assert [e["phase"] for e in events if e["kind"] == "phase"] == ["approach", "policy"]
    assert events[0]["text"] == task.eval[0] and events[0]["task"] == task.name
    assert events[1]["pixel"] == pytest.approx(prediction["pixel"])
    assert events[-1]["success"] is False and events[-1]["reason"] == "budget"
    wait_for(lambda: rec_id in app.store.recordings(), what="the recording registered for annotation")


def test_a_chain_runs_its_subtasks_in_turn_and_stop_gives_teleop_the_arm(app):
    agent = app.agent
    agent.set_kind("expert")
    tasks = agent.run_chain(CHAIN_SEED)
    assert tasks == sample_chains(1, CHAIN_SEED)[0].tasks and len(tasks) == 5
    wait_for(lambda: [r["result"] for r in agent.status()["chain"][:3]] == ["success", "success", "running"],
             timeout=30, what="two subtasks done and the third acting")
    assert agent.stop()
    status = _finished(agent, timeout=5)
    rows = status["chain"]
    assert [r["result"] for r in rows] == ["success", "success", "stopped", "pending", "pending"]
    assert [r["instruction"] for r in rows] == [get_task(t).eval[0] for t in tasks], "the held-out wordings"
    assert status["completed"] == 2 and status["verdict"]["reason"] == "stopped" and not agent.stop()
    table = chain_table(rows)
    assert table.count("</span> success") == 2 and "</span> stopped" in table and len(table.splitlines()) == 7

    # teleop has the arm again
    tcp = app.teleop.tcp_pose()[0]
    goal, wxyz = app.teleop.goal_pose()
    app.teleop.set_target(goal + [0.0, 0.06, 0.04], wxyz)
    wait_for(lambda: np.linalg.norm(app.teleop.tcp_pose()[0] - tcp - [0.0, 0.06, 0.04]) < 0.015, what="teleop to move")


def test_moving_the_gizmo_stops_the_agent_where_the_arm_is(app):
    agent = app.agent
    agent.set_kind("expert")
    task = get_task("open_drawer")
    _start_state(app, task)
    over = []
    agent.run_listeners.append(over.append)
    try:
        agent.run(task.train[0])
        wait_for(lambda: agent.status()["steps"] >= 10, what="the expert to act")
        goal, wxyz = app.teleop.goal_pose()
        app.teleop.set_target(goal + [0.2, 0, 0], wxyz)  # the grab; this pose is not where teleop goes
        status = _finished(agent, timeout=5)
    finally:
        agent.run_listeners.remove(over.append)
    assert status["verdict"]["reason"] == "stopped" and over == [True], "taken over by the gizmo, not by Stop"
    tcp = app.teleop.tcp_pose()[0]
    goal, wxyz = app.teleop.goal_pose()
    assert np.linalg.norm(goal - tcp) < 0.05, "the goal stays where the arm is"
    app.teleop.set_target(goal + [0.0, 0.0, 0.05], wxyz)
    wait_for(lambda: app.teleop.tcp_pose()[0][2] - tcp[2] > 0.035, what="teleop to move")


def test_free_text_is_judged_by_the_nearest_catalog_task_and_can_be_overridden():
    judge = TaskJudge()
    assert judge.judge("Pull the drawer open.").how == "catalog"
    for text, task in (("push the pink block right", "push_pink_block_right"),
                       ("push the pink block left", "push_pink_block_left"),
                       ("make the green light go out", "turn_off_green_light"),
                       ("take the blue block out of the drawer", "lift_blue_block_drawer")):
        judged = judge.judge(text)
        assert (judged.task, judged.how) == (task, "nearest"), (text, judged)
        assert 0 < judged.score < 1 and task in judged.describe() and judged.wording in judge.wordings
    assert judge.judge("push the pink block right", "open_drawer").task == "open_drawer"
    with pytest.raises(UserError, match="no catalog task 'open_the_box'"):
        judge.judge("open the box", "open_the_box")


def test_bad_input_is_refused_with_a_message(app, tmp_path):
    agent = app.agent
    agent.set_kind("hulc2")
    with pytest.raises(UserError, match="the instruction is empty"):
        agent.run("   ")
    with pytest.raises(UserError, match=f"at most {MAX_INSTRUCTION}"):
        agent.run("open the drawer " * 40)
    with pytest.raises(UserError, match="no agent 'hulc3'; choose one of hulc2, hulc, expert, approach"):
        agent.set_kind("hulc3")
    app.teleop.start_recording()
    try:
        with pytest.raises(UserError, match="stop the teleop recording first"):
            agent.run_chain(0)
    finally:
        app.teleop.stop_recording()
    assert not agent.running

    # no policy at all; then a policy whose image encoder is gone
    store = AnnotationStore(tmp_path / "a.sqlite3")
    models = _copy_demos(tmp_path / "models", "demo-affordance")
    bare = AgentController(app.teleop, ModelsController(models, tmp_path, store), tmp_path)
    assert bare.status()["models"] == {"affordance": "demo-affordance", "policy": None}
    assert "policy: none (train one or choose one in the Train tab)" in models_text(bare.status())
    with pytest.raises(UserError, match="the hulc2 agent needs an active policy model: train one or choose one in the "
                                        "Train tab"):
        bare.run("open the drawer")
    shutil.copytree(DEMOS / "demo-policy", models / "moved-policy")
    config = json.loads((models / "moved-policy" / "config.json").read_text())
    config["encoders"]["static"]["folder"] = str(tmp_path / "gone")
    (models / "moved-policy" / "config.json").write_text(json.dumps(config))
    with pytest.raises(UserError, match=r"the hulc2 agent could not be loaded \(demo-affordance, moved-policy\): .*gone"):
        bare.run("open the drawer")
    assert "could not be loaded" in bare.status()["load_error"] and not bare.running
    assert app.teleop.loop.source_name == "teleop"
