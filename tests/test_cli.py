import json
import subprocess
import sys


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hulc2_app.cli", *args], capture_output=True, text=True, timeout=300)


def test_tasks_json():
    out = _cli("tasks", "--json")
    assert out.returncode == 0, out.stderr
    tasks = json.loads(out.stdout)["tasks"]
    assert {"name", "category", "train", "eval"} <= set(tasks[0])


def test_expert_chains_and_play_json():
    out = json.loads(_cli("expert", "--trials", "1", "--tasks", "open_drawer,turn_on_red_light", "--json", "--quiet").stdout)
    assert set(out["tasks"]) == {"open_drawer", "turn_on_red_light"} and 0 <= out["overall_rate"] <= 1
    out = json.loads(_cli("chains", "--count", "2", "--run", "--json", "--quiet").stdout)
    assert len(out["chains"]) == 2 and set(out["success_rate"]) == {"1", "2", "3", "4", "5"}
    out = json.loads(_cli("play", "--steps", "60", "--json", "--no-render").stdout)
    assert out["steps"] == 60 and out["blocks_lost"] == [] and out["steps_per_second"] > 0


def test_bad_input_is_a_clear_error_not_a_traceback():
    for args in (("expert", "--tasks", "fly_away"), ("chains", "--count", "0"), ("play", "--steps", "-5")):
        out = _cli(*args)
        assert out.returncode == 2
        assert "Traceback" not in out.stderr and out.stderr.startswith("hulc2-app")


def test_serve_is_the_default_command_and_refuses_remote_hosts_without_the_flag():
    out = _cli("--host", "8.8.8.8", "--headless")
    assert out.returncode == 2 and "--allow-remote" in out.stderr
    out = _cli("--help")
    assert out.returncode == 0 and "serve" in out.stdout
