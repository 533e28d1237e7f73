"""The command line without --json: lines and tables with rounded figures and names, as a person reads them.

The commands run for real (in process, through main()); --json stays the result as it was.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from hulc2_app.cli import main
from hulc2_app.cli.human import render
from hulc2_app.record.collect import CollectReport, WorkerResult
from hulc2_app.tasks.catalog import CATALOG
from hulc2_app.wording import duration, figure, percent, plural, plus_minus

ROOT = Path(__file__).parents[1]


def _unrounded(text: str) -> list[str]:
    """Decimals printed to more than three significant digits (more than anyone reads)."""
    return [n for n in re.findall(r"(?<![\w.])\d+\.\d+(?![\w.])", text) if len(n.replace(".", "").lstrip("0")) > 3]


def _run(capsys, *argv: str) -> str:
    """The command's human output (checked for placeholders and unrounded figures)."""
    assert main(list(argv)) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "use --json>" not in out and not _unrounded(out), out
    return out


def _json(capsys, *argv: str):
    assert main([*argv, "--json"]) == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out)


def test_figures_counts_and_uncertainties_are_worded_for_people():
    assert _unrounded("wall_seconds: 2.595720471000277 · 0.0111 · 12346 · v1.2.3 · 588.3") == ["2.595720471000277",
                                                                                                "588.3"]
    assert [figure(v) for v in (2.595720471000277, 588.34598, 12345.6, 0.00123456, 40.0, -0.0)] == \
           ["2.6", "588", "12346", "0.00123", "40", "0"]
    assert [duration(s) for s in (2.5957, 95.3, 4000)] == ["2.6 s", "1 min 35 s", "1 h 07 min"]
    assert plus_minus(121.6, 0.04, "cm") == "121.6 ± 0.04 cm" and plus_minus(121.6, 2.34, "cm") == "121.6 ± 2.3 cm"
    assert (plural(1, "window"), plural(0, "window"), plural(2, "entry", "entries")) == \
           ("1 window", "0 windows", "2 entries")
    assert percent(0.953) == "95.3%"


def test_tasks_is_a_table_of_names_and_wordings(capsys):
    out = _run(capsys, "tasks").splitlines()
    assert out[0].split() == ["task", "category", "wordings", "instruction"]
    rows = {line.split()[0]: line for line in out[1:len(CATALOG) + 1]}
    assert list(rows) == [t.name for t in CATALOG]
    assert all(rows[t.name].endswith(t.train[0]) and rows[t.name].split()[2] == str(len(t.train)) for t in CATALOG)
    assert out[-1].startswith("43 tasks")
    assert _json(capsys, "tasks")["tasks"] == [t.to_dict() for t in CATALOG], "--json as it was"


def test_play_names_the_task_it_failed_and_why(capsys):
    result = _json(capsys, "play", "--steps", "600", "--no-render")
    assert {"steps", "simulated_seconds", "wall_seconds", "steps_per_second", "tasks_attempted", "tasks_succeeded",
            "blocks_lost", "rendering"} < set(result), "the keys --json had, and the new one"
    failed = result["failed"]
    assert len(failed) == result["tasks_attempted"] - result["tasks_succeeded"] > 0
    out = _run(capsys, "play", "--steps", "600", "--no-render")
    assert f"tasks: {result['tasks_attempted']} attempted, {result['tasks_succeeded']} succeeded" in out
    for event in failed:  # seed 0's last task is cut off by the end of play
        assert f"failed: {event['task']} (steps {event['start_step']}-{event['end_step']}): {event['why']}" in out
    assert "play ended" in failed[-1]["why"] and re.search(r"in \d+(\.\d+)? s: \d+ steps/s, physics only", out)


def test_expert_and_chains_read_as_tables(capsys):
    out = _run(capsys, "expert", "--trials", "1", "--tasks", "open_drawer", "--quiet")
    assert re.search(r"^  task +success +trials +rate", out, re.M)
    assert re.search(r"^  open_drawer +1 +1 +100%", out, re.M) and "overall_rate:    100%" in out
    out = _run(capsys, "chains", "--count", "2", "--seed", "3")
    chains = _json(capsys, "chains", "--count", "2", "--seed", "3")["chains"]
    assert out.startswith("2 chains (seed 3)")
    assert all(" -> ".join(tasks) in out for tasks in chains)


def test_data_commands_read_as_lines_and_tables(tmp_path, capsys):
    recordings = tmp_path / "recordings"
    out = _run(capsys, "collect", "--minutes", "0.2", "--workers", "1", "--out", str(recordings), "--quiet")
    assert re.search(r"^wall_seconds: +\d+(\.\d+)? s$", out, re.M), out
    assert re.search(r"^  worker +path +frames +bytes", out, re.M) and " MB " in out
    result = _json(capsys, "collect", "--minutes", "0.2", "--workers", "1", "--out", str(tmp_path / "again"),
                   "--quiet")
    assert re.search(rf"^tasks: {result['tasks_attempted']} attempted, {result['tasks_succeeded']} succeeded", out,
                     re.M) and re.search(r"^  task +attempted +succeeded +failed +cut_short$", out, re.M)
    assert all(re.search(rf"^  {task} +{row['attempted']} ", out, re.M) for task, row in result["per_task"].items())
    path = next(recordings.glob("*.mcap"))
    out = _run(capsys, "info", str(path))
    assert "frames:       180" in out and "duration_s:   12 s" in out and re.search(r"^  /robot_obs: +180$", out, re.M)
    out = _run(capsys, "annotate", "auto", "--recordings", str(recordings), "--fraction", "0.02")
    added = _json(capsys, "annotate", "stats", "--recordings", str(recordings))["windows"]
    assert re.search(rf"^added: +{added}$", out, re.M)
    out = _run(capsys, "annotate", "stats", "--recordings", str(recordings))
    assert re.search(r"^share_covered: +\d+(\.\d+)?%$", out, re.M)
    assert re.search(r"^  task +windows +per_hour$", out, re.M) and re.search(r"^  open_drawer +\d+ +\d", out, re.M)
    _run(capsys, "labels", "extract", "--recordings", str(recordings))
    out = _run(capsys, "cache", "build", "--recordings", str(recordings), "--quiet")
    assert re.search(rf"^  {re.escape(path.name)} +180 ", out, re.M)
    assert _run(capsys, "cache", "prune", "--recordings", str(recordings), "--dry-run").strip() == "no stale caches"
    assert _run(capsys, "recover", str(recordings)).strip() == "nothing to recover"


def test_collect_names_the_tasks_that_failed():
    report = CollectReport([
        WorkerResult(0, "a.mcap", 900, 10**6, 3, 1, [], 9.0, per_task={
            "open_drawer": {"attempted": 2, "succeeded": 0, "failed": 2, "cut_short": 0},
            "push_red_block_left": {"attempted": 1, "succeeded": 1, "failed": 0, "cut_short": 0}}),
        WorkerResult(1, "b.mcap", 900, 10**6, 3, 1, [], 9.0, per_task={
            "open_drawer": {"attempted": 1, "succeeded": 1, "failed": 0, "cut_short": 0},
            "stack_block": {"attempted": 1, "succeeded": 0, "failed": 1, "cut_short": 0},
            "lift_red_block_table": {"attempted": 1, "succeeded": 0, "failed": 0, "cut_short": 1}})], 10.0)
    result = report.to_dict(15.0)
    assert result["per_task"]["open_drawer"] == {"attempted": 3, "succeeded": 1, "failed": 2, "cut_short": 0}
    out = render(result, "collect")
    assert "tasks: 6 attempted, 2 succeeded, 1 cut short by the end of play" in out
    assert "failed: open_drawer 2 of 3, stack_block 1 of 1" in out, out
    assert re.search(r"^  open_drawer +3 +1 +2 +0$", out, re.M) and "per_task" not in out.split("workers:")[1]


def test_a_training_result_shows_its_figures_in_their_units():
    best = {"epoch": 2, "step": 1324, "val_pixel_error": 0.93712, "val_depth_error_m": 0.0031468, "elapsed_s": 2533.2}
    out = render({"checkpoint": "models/demo-affordance", "train_samples": 5000, "best": best}, "train affordance")
    assert re.search(r"^  val_pixel_error: +0\.937 px$", out, re.M)
    assert re.search(r"^  val_depth_error_m: +0\.315 cm$", out, re.M) and "elapsed_s:         42 min 13 s" in out
    policy = {"step": 10000, "val_nll": 20.81, "val_gripper_accuracy": 0.98585}
    assert re.search(r"^  val_gripper_accuracy: +98\.6%$", render({"best": policy}, "train policy"), re.M)
    assert render({"report": ["results.html"]}, "report") == "report: results.html"  # `eval`'s report command
