"""The Agent tab's server side on the live sim (real MuJoCo at 15 Hz, the demo checkpoints): instructions
judged by a catalog task, agents acting instead of teleop and handing back, chains, abstract instructions
planned, edited and run in closed loop, verdicts, recordings."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import wait_for
from helpers.llm import chat

from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.language import MAX_INSTRUCTION
from hulc2_app.planning.api import STOP, PlanError
from hulc2_app.planning.closed_loop import LoopConfig, PlanExecution, observe, seeded_scene
from hulc2_app.planning.parser import parse_plan
from hulc2_app.record.reader import Recording
from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.chains import sample_chains
from hulc2_app.tasks.episode import RolloutResult
from hulc2_app.tasks.start_states import sample_start
from hulc2_app.tasks.symbolic import apply_effects, symbolic_from_layout
from hulc2_app.ui.agent import AgentController
from hulc2_app.ui.agent_tab import chain_table, models_text, plan_steps_table, plan_table, status_text
from hulc2_app.ui.controller import AppController, UserError
from hulc2_app.ui.images import code
from hulc2_app.ui.judge import TaskJudge
from hulc2_app.ui.models import ModelsController
from hulc2_app.ui.plan_run import EditedPlanner, backend_text, edited_plan, plan_text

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
    assert "</span> **success\\: the oracle saw" in text and "judged by the oracle as `turn_on_red_light`" in text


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
        # every step's frame, and the state the run ended in
        assert rec.metadata["source"] == "agent" and len(rec) == status["steps"] + status["approach_steps"] + 1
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
    for text, task in (("shove the pink one rightward", "push_pink_block_right"),  # not catalog wordings
                       ("shove the pink one leftward", "push_pink_block_left"),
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


def _seeded(app, seed):
    """The live scene reset to a seed's layout (as chains and `plan --seed` draw it), teleop holding the arm."""
    loop = app.teleop.loop

    def apply(env):
        loop.obs = env.reset(scene=seeded_scene(seed))
        loop.sync_goal_to_target()
        loop.gripper = 1.0

    loop.call(apply)


def test_an_abstract_instruction_is_planned_edited_and_carried_out_subtask_by_subtask(app):
    agent = app.agent
    agent.set_kind("expert")
    _seeded(app, 1)  # red and green lights on, drawer closed
    plan = agent.plan("turn off all the lights")
    assert [c.code for c in plan.calls] == ["push_button('red')", "push_button('green')"]
    assert [(s.task, s.instruction) for s in plan.steps] == [("turn_off_red_light", "turn off the red light"),
                                                           ("turn_off_green_light", "turn off the green light")]
    # the user drops the green light and adds the drawer; the box is grounded as it would run
    edited = "push_button('red')\nopen_drawer()  # and the drawer\n"
    checked = agent.check_plan(edited)
    assert [s.task for s in checked.steps] == ["turn_off_red_light", "open_drawer"]
    assert f"| 2 | {code('open_drawer()')} | open\\_drawer | open the drawer |" in plan_steps_table(checked)
    started = agent.run_plan(edited, record=True)
    assert started.backend == "edited"
    wait_for(lambda: (agent.status()["plan"] or {}).get("rows", [{}])[0].get("result") == "running",
             what="the first subtask acting")
    assert [r["result"] for r in agent.status()["plan"]["rows"]] == ["running", "pending"]
    status = _finished(agent)
    plan_status = status["plan"]
    assert plan_status["done"] and plan_status["stopped"] is None and plan_status["replans"] == []
    rows = plan_status["rows"]
    assert [(r["task"], r["result"], r["retry"]) for r in rows] == [("turn_off_red_light", "success", 0),
                                                                 ("open_drawer", "success", 0)]
    assert all(0 < r["steps"] < status["budget"] for r in rows)
    assert [a["success"] for a in plan_status["execution"]["attempts"]] == [True, True]
    state = app.teleop.loop.call(observe)
    assert state.drawer_open and not state.lights["red"] and state.lights["green"], "the edited plan, not the first"
    table = plan_table(plan_status)
    assert table.count("</span> success") == 2 and "done: every subtask succeeded" in table
    assert app.teleop.loop.source_name == "teleop"

    saved = Path(wait_for(lambda: agent.status()["recording"]["saved"], what="the saved recording"))
    with Recording(saved) as rec:
        tasks = [(e["kind"], e.get("task")) for e in rec.events() if e["kind"] in ("instruction", "task")]
    assert tasks == [("instruction", "turn_off_red_light"), ("task", "turn_off_red_light"),
                     ("instruction", "open_drawer"), ("task", "open_drawer")]


def test_a_hostile_or_impossible_plan_is_refused_with_its_line_and_nothing_runs(app):
    agent = app.agent
    agent.set_kind("expert")
    _seeded(app, 1)
    agent.plan("turn off all the lights")
    for text, message in (("push_button('red')\nimport os", r"line 2 of the plan, 'import os': imports are not allowed"),
                          ("open_drawer().x", r"line 1 .*attribute access"),
                          ("pick_and_place('gold_block', 'drawer')", r"line 1 .*unknown object 'gold_block'"),
                          ("push_button('red')\n\nclose_drawer()\nplace('drawer')",
                           r"line 4, place\('drawer'\) cannot run here: the hand must hold a block")):
        with pytest.raises(PlanError, match=message):
            agent.check_plan(text)
        with pytest.raises(PlanError, match=message):
            agent.run_plan(text)
        assert not agent.running and app.teleop.loop.source_name == "teleop"
    with pytest.raises(PlanError, match="does not understand 'juggle the blocks'"):
        agent.plan("juggle the blocks")
    with pytest.raises(UserError, match="nothing to do"):
        agent.run_plan("close_drawer()")  # closed already: skipped


def test_stop_ends_a_plan_between_or_during_its_subtasks(app):
    agent = app.agent
    agent.set_kind("expert")
    _seeded(app, 3)  # all three lights on
    plan = agent.plan("turn off all the lights")
    assert len(plan.steps) == 3
    agent.run_plan(plan_text(plan))
    wait_for(lambda: [r["result"] for r in agent.status()["plan"]["rows"]][:2] == ["success", "running"],
             timeout=30, what="the second subtask acting")
    assert agent.stop()
    status = _finished(agent, timeout=5)
    assert [r["result"] for r in status["plan"]["rows"]] == ["success", "stopped"]
    assert status["plan"]["stopped"] == "stopped: Stop was pressed" and not status["plan"]["done"]


def test_an_edited_plan_is_replanned_from_its_own_calls():
    """A failed subtask of an edited plan: retried, then replanned from that call on in the state now (not from
    the planner's reading of the instruction, which the edit overrode)."""
    state = symbolic_from_layout(seeded_scene(1))  # red and green lights on, drawer closed
    calls = parse_plan("open_drawer()\npush_button('red')\npick_and_place('red_block', 'drawer')")
    plan = edited_plan("tidy up", calls, state)
    assert [(s.task, s.goal) for s in plan.steps] == [("open_drawer", 0), ("turn_off_red_light", 1),
                                                     ("lift_red_block_table", 2), ("place_in_drawer", 2)]
    execution = PlanExecution(EditedPlanner(calls), "tidy up", state, LoopConfig(max_retries=1), plan=plan)
    verdicts = iter([True, False, False, True, True, True])
    while (step := execution.next(state)) is not None:
        success = next(verdicts)
        if success:
            state = apply_effects(state, get_task(step.task).effects)
        execution.report(RolloutResult(step.task, step.instruction, success, 30, None if success else "budget"), state)
    result = execution.result
    assert result.done and [(a.task, a.retry, a.plan) for a in result.attempts] == [
        ("open_drawer", 0, 0), ("turn_off_red_light", 0, 0), ("turn_off_red_light", 1, 0),
        ("turn_off_red_light", 0, 1), ("lift_red_block_table", 0, 1), ("place_in_drawer", 0, 1)]
    assert result.replans == [{"after": 3, "why": "push_button('red') (turn_off_red_light) failed: budget"}]
    assert [c.code for c in result.plans[1].calls] == [c.code for c in calls[1:]] and result.plans[1].calls[0].line == 2
    assert state.location["red"] == "drawer" and state.lights["green"], "the green light was not in the edited plan"


def test_the_language_model_backend_is_shown_from_the_environment_without_its_key(monkeypatch):
    monkeypatch.setenv("HULC2_LLM_BASE_URL", "http://127.0.0.1:9/v1")
    monkeypatch.setenv("HULC2_LLM_MODEL", "tiny-planner")
    monkeypatch.setenv("HULC2_LLM_API_KEY", "sk-very-secret")
    shown = backend_text("openai")
    assert code("tiny-planner") in shown and code("http://127.0.0.1:9/v1") in shown and "key set" in shown
    assert "secret" not in shown
    assert backend_text("offline") == "the built-in planner (no model needed)"


def test_the_language_model_backend_plans_on_the_live_scene(app, llm_server, monkeypatch):
    monkeypatch.setenv("HULC2_LLM_BASE_URL", llm_server.url)
    monkeypatch.setenv("HULC2_LLM_API_KEY", "sk-very-secret")
    _seeded(app, 1)  # red and green on
    llm_server.reply = lambda body: chat("push_button('green')\nopen_drawer()\n" + STOP)
    plan = app.agent.plan("make it dark and open the drawer", "openai")
    assert plan.backend == "openai" and [s.task for s in plan.steps] == ["turn_off_green_light", "open_drawer"]
    prompt = llm_server.requests[-1][2]["messages"][-1]["content"]
    assert "'red_light': 'on', 'green_light': 'on'" in prompt, "the state line is the live scene's"
    llm_server.reply = lambda body: chat("import os\n" + STOP)
    with pytest.raises(PlanError, match="line 1 of the plan, 'import os'"):
        app.agent.plan("make it dark", "openai")
