"""The long-horizon benchmark (`eval`): seeded chains with any agent, the same table from worker processes,
failures said with their cause, chains written as recordings, the report, and bad input refused."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hulc2_app.evaluate.benchmark import BenchmarkSpec, run_benchmark
from hulc2_app.evaluate.failures import AFFORDANCE_MISS, diagnose, expert_interaction, release_lands
from hulc2_app.evaluate.paraphrases import EvaluationError
from hulc2_app.evaluate.report import markdown, write_report
from hulc2_app.record.reader import Recording
from hulc2_app.sim import layout
from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.chains import sample_chains
from hulc2_app.tasks.expert import run_task
from hulc2_app.tasks.oracle import detect
from hulc2_app.tasks.start_states import sample_start
from hulc2_app.tasks.symbolic import snapshot

MODELS = Path(__file__).parents[1] / "models"
DEMO = {"affordance": str(MODELS / "demo-affordance"), "policy": str(MODELS / "demo-policy")}


def _table(summary: dict) -> tuple:
    return (summary["success_at"], summary["average_length"], summary["tasks"],
            [[(r["task"], r["success"], r["steps"]) for r in c["runs"]] for c in summary["results"]])


def test_the_expert_completes_chains_and_workers_give_the_same_table_as_one_process():
    one = run_benchmark(BenchmarkSpec("expert", seed=3), chains=4)
    assert one["average_length"] == 5.0 and one["success_at"] == {str(k): 1.0 for k in range(1, 6)}
    assert sum(t["attempts"] for t in one["tasks"].values()) == 20 and not one["failures"]
    assert [c["tasks"] for c in one["results"]] == [c.tasks for c in sample_chains(4, 3)]
    two = run_benchmark(BenchmarkSpec("expert", seed=3), chains=4, workers=2)
    assert _table(two) == _table(one) and two["workers"] == 2


def test_learned_agents_give_the_same_table_from_two_workers():
    spec = BenchmarkSpec("hulc2", seed=21, max_steps=3, **DEMO)
    assert _table(run_benchmark(spec, chains=2, workers=2)) == _table(run_benchmark(spec, chains=2))


def test_hulc2_runs_a_chain_end_to_end_recorded_and_says_why_it_failed(tmp_path, physics_env):
    """Two policy steps per subtask cannot finish anything: the chain ends at its first subtask, after the
    unbudgeted approach, with the cause; the recording holds the agent's thoughts as events."""
    spec = BenchmarkSpec("hulc2", seed=11, max_steps=2, record=str(tmp_path / "runs"), **DEMO)
    summary = run_benchmark(spec, chains=1)
    (chain,) = summary["results"]
    (run,) = chain["runs"]
    assert chain["completed"] == 0 and not run["success"] and run["steps"] == 2 and run["approach_steps"] > 0
    assert run["cause"] in ("affordance", "budget", "unreachable") and run["why"]
    assert run["prediction"]["style"] is not None and summary["failures"] == {run["cause"]: 1}
    # the miss is measured against the expert's own interaction from the subtask's start state, and decides the cause
    physics_env.reset(scene=sample_chains(1, 11)[0].scene)
    stick = expert_interaction(physics_env, get_task(chain["tasks"][0]))
    miss = run["affordance_miss"]
    assert miss["kind"] == stick.kind and miss["px"] == pytest.approx(
        float(np.linalg.norm(np.asarray(run["prediction"]["pixel"]) - stick.pixel)), abs=1e-6)
    assert (run["cause"] == "affordance") == (miss["m"] > AFFORDANCE_MISS)
    assert run["instruction"] == get_task(chain["tasks"][0]).eval[0]  # the held-out wording
    with Recording(chain["recording"]) as recording:
        assert len(recording) == run["approach_steps"] + run["steps"] + 1  # and the state it ended in
        events = recording.events()
    kinds = [e["kind"] for e in events]
    assert kinds[:3] == ["instruction", "affordance", "phase"] and kinds[-1] == "task"
    assert [e["phase"] for e in events if e["kind"] == "phase"] == ["approach", "policy"]
    assert events[-1]["success"] is False and events[-1]["task"] == chain["tasks"][0]


def test_a_recorded_chain_is_judged_from_its_frames_as_it_was_live(tmp_path, physics_env):
    # the oracle reading a recorded run (annotating it) must see each success the live verdict saw: a subtask's
    # span ends at the state its last action led to, the last one written when the file closes
    summary = run_benchmark(BenchmarkSpec("expert", seed=3, record=str(tmp_path / "runs")), chains=1)
    (chain,) = summary["results"]
    with Recording(chain["recording"]) as recording:
        spans = [e for e in recording.events() if e["kind"] == "task"]
        assert [e["task"] for e in spans] == chain["tasks"] and all(e["success"] for e in spans)
        assert spans[-1]["end_frame"] == len(recording) - 1
        for span in spans:
            physics_env.set_state(recording.frame(span["start_frame"], images=False)["state"])
            before = snapshot(physics_env)
            physics_env.set_state(recording.frame(span["end_frame"], images=False)["state"])
            assert span["task"] in detect(before, snapshot(physics_env)), span


def test_a_paraphrase_file_is_used_as_given(physics_env):
    chain = sample_chains(1, 5)[0]
    wording = "do the thing nobody ever wrote down"
    summary = run_benchmark(BenchmarkSpec("expert", seed=5, paraphrases={chain.tasks[0]: [wording]}), chains=1)
    runs = summary["results"][0]["runs"]
    assert runs[0]["instruction"] == wording and runs[1]["instruction"] == get_task(chain.tasks[1]).eval[0]
    assert summary["paraphrases"] == [chain.tasks[0]]


def test_failures_are_told_apart_affordance_first_then_the_approach_then_the_budget(physics_env):
    task = get_task("open_drawer")
    physics_env.reset(scene=sample_start(task, np.random.default_rng(0)))
    before = physics_env.get_state()
    stick = expert_interaction(physics_env, task)
    assert np.array_equal(physics_env.get_state(), before), "the expert's trial run left the scene as it was"
    handle = layout.DRAWER_HANDLE - [physics_env.drawer(), 0, 0]
    assert stick.kind == "press" and np.linalg.norm(stick.point - handle) < 0.03 and 0 <= stick.pixel[0] < 200
    assert expert_interaction(physics_env, get_task("place_in_slider")) is None  # nothing is held
    far = {"world": (stick.point + [AFFORDANCE_MISS + 0.03, 0, 0]).tolist(), "pixel": (stick.pixel + 30).tolist()}
    near = {"world": stick.point.tolist(), "pixel": stick.pixel.tolist()}
    cause, why = diagnose("budget", None, 180, {"prediction": far, "approach_left_m": 0.0}, stick)
    assert cause == "affordance" and why == "the affordance missed by 42 px (7 cm from the expert's press point)"
    assert diagnose("budget", None, 180, {"prediction": near, "approach_left_m": 0.08}, stick)[0] == "unreachable"
    assert diagnose("budget", None, 180, {"prediction": near, "approach_left_m": 0.005}, stick) == (
        "budget", "it ran out of its 180 steps before the oracle saw the task done")
    assert diagnose("error", "NaN action", 180, {}, None) == ("error", "the agent failed: NaN action")
    assert diagnose("gave_up", "done", 180, {"prediction": far}, stick)[0] == "affordance"


@pytest.mark.parametrize("name", ["stack_block", "place_in_slider"])
def test_a_release_is_judged_by_where_letting_go_lands(physics_env, name):
    # placing and stacking: play lets go anywhere on the surface (or on any block), so a release is a hit when
    # the block let go at the predicted point does the task, whatever its distance to the expert's own release
    task = get_task(name)
    physics_env.reset(scene=sample_start(task, np.random.default_rng(1)))
    before = physics_env.get_state()
    stick = expert_interaction(physics_env, task)
    assert stick.kind == "release"
    assert release_lands(physics_env, task, stick, stick.point) is True
    assert release_lands(physics_env, task, stick, stick.point + [0, 0, 0.06]) is True  # dropped from higher up
    off = stick.point + [0.2, 0, 0]  # on the table in front
    assert release_lands(physics_env, task, stick, off) is False
    assert np.array_equal(physics_env.get_state(), before), "the trial releases left the scene as it was"
    prediction = {"world": off.tolist(), "pixel": stick.pixel.tolist()}
    cause, why = diagnose("budget", None, 180, {"prediction": prediction, "approach_left_m": 0.0}, stick, lands=False)
    assert cause == "affordance"
    assert why == "letting go at the predicted point would not do the task (20 cm from the expert's release)"
    # a point far from the expert's release that lands is no affordance miss: the policy had what it needed
    assert diagnose("budget", None, 180, {"prediction": prediction, "approach_left_m": 0.0}, stick, lands=True)[0] == "budget"


def test_the_report_puts_agents_side_by_side(tmp_path):
    summaries = [run_benchmark(BenchmarkSpec("expert", seed=2), chains=2)]
    fake = json.loads(json.dumps(summaries[0]))  # a second agent's figures, to see two columns
    fake.update(agent="hulc", policy="models/some-policy", average_length=1.5, failures={"budget": 2})
    fake["success_at"] = {"1": 1.0, "2": 0.5, "3": 0.0, "4": 0.0, "5": 0.0}
    text = markdown([summaries[0], fake])
    assert "| expert | 2 | 100% | 100% | 100% | 100% | 100% | **5.00**" in text
    assert "| hulc (some-policy) | 2 | 100% | 50% | 0% |" in text and "| budget | 0 | 2 |" in text
    (page,) = write_report([summaries[0], fake], tmp_path / "r.html")
    html = page.read_text()
    assert html.count("<rect") >= 12 and "hulc (some-policy): average length 1.50" in html and "<table>" in html
    md, svg = write_report([fake], tmp_path / "r.md")
    assert f"]({svg.name})" in md.read_text() and svg.read_text().startswith("<svg")
    with pytest.raises(EvaluationError, match="a report is .html or .md"):
        write_report(summaries, tmp_path / "r.pdf")


def test_bad_settings_are_refused_before_any_chain_runs(tmp_path):
    with pytest.raises(EvaluationError, match="number of chains must be a whole number from 1"):
        run_benchmark(BenchmarkSpec("expert"), chains=0)
    with pytest.raises(EvaluationError, match="number of workers"):
        run_benchmark(BenchmarkSpec("expert"), chains=1, workers=0)
    with pytest.raises(EvaluationError, match="unknown task names 'fly'"):
        run_benchmark(BenchmarkSpec("expert", paraphrases={"fly": ["fly away"]}), chains=1)
    with pytest.raises(EvaluationError, match="instruction 1: .*empty"):
        run_benchmark(BenchmarkSpec("expert", paraphrases={"open_drawer": ["   "]}), chains=1)


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "hulc2_app.cli", *args], capture_output=True, text=True, timeout=300,
                          cwd=cwd)


def test_the_eval_and_report_commands(tmp_path):
    out = _cli("eval", "--agent", "expert", "--chains", "2", "--seed", "4", "--quiet", "--json",
               "--report", str(tmp_path / "r.md"))
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["agents"][0]["average_length"] == 5.0 and Path(result["report"][0]).is_file()
    (tmp_path / "a.json").write_text(out.stdout)
    human = _cli("eval", "--agent", "expert", "--chains", "1", "--quiet")
    assert human.returncode == 0 and "| expert | 1 | 100%" in human.stdout and "<" not in human.stdout
    combined = _cli("report", str(tmp_path / "a.json"), str(tmp_path / "a.json"), "--out", str(tmp_path / "b.html"))
    assert combined.returncode == 0, combined.stderr and (tmp_path / "b.html").is_file()
    (tmp_path / "bad.json").write_text('{"agents": [{"agent": "x"}]}')
    for args, message in (
        (("eval", "--agent", "hulc3"), "invalid choice: 'hulc3'"),
        (("eval", "--agent", "hulc2", "--models", str(tmp_path / "empty"), "--chains", "1"),
         "has no usable one; train one (`train affordance`) or name one with --affordance"),
        (("eval", "--agent", "hulc", "--policy", str(tmp_path / "gone"), "--chains", "1"), "does not exist"),
        (("eval", "--agent", "expert", "--report", str(tmp_path / "r.pdf")), "writes .html or .md"),
        (("report", str(tmp_path / "bad.json"), "--out", str(tmp_path / "c.html")), "is not the output of `eval --json`"),
    ):
        refused = _cli(*args)
        assert refused.returncode != 0 and message in refused.stderr, (args, refused.stderr)
        assert "Traceback" not in refused.stderr


def test_no_second_look_is_said_in_the_summary():
    out = _cli("eval", "--agent", "approach", "expert", "--chains", "1", "--seed", "4", "--affordance",
               DEMO["affordance"], "--no-second-look", "--quiet", "--json")
    assert out.returncode == 0, out.stderr
    approach, expert = json.loads(out.stdout)["agents"]
    assert (approach["second_look"], expert["second_look"]) == (False, None)
    assert approach["results"][0]["runs"][0]["approach_steps"] > 0


def test_the_yardstick_finds_a_press_by_a_hand_that_stayed_closed_since_the_last_one(physics_env):
    """After pushing the slider the closed fingers still touch its knob: the drawer's handle, touched next
    without the hand opening in between, is a new press (it was no interaction at all before)."""
    chain = sample_chains(1, 1000)[0]
    assert chain.tasks[1:3] == ["move_slider_left", "open_drawer"]
    physics_env.reset(scene=chain.scene)
    for name in chain.tasks[:2]:
        assert run_task(physics_env, get_task(name)).success
    assert physics_env.observe()["robot_obs"][-1] < 0  # still closed
    stick = expert_interaction(physics_env, get_task("open_drawer"))
    handle = layout.DRAWER_HANDLE - [physics_env.drawer(), 0, 0]
    assert stick.kind == "press" and np.linalg.norm(stick.point - handle) < 0.03
