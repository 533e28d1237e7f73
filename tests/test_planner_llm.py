"""The OpenAI-compatible backend against a loopback llm_server in the test that speaks the protocol."""

from __future__ import annotations

import json
import time

import pytest
from helpers.llm import LoopbackLLM, chat

from hulc2_app.planning.api import STOP
from hulc2_app.planning.closed_loop import seeded_scene
from hulc2_app.planning.llm import LLMConfig, LLMError, LLMPlanner
from hulc2_app.planning.parser import PlanParseError
from hulc2_app.planning.prompt import state_line
from hulc2_app.tasks.symbolic import symbolic_from_layout

KEY = "sk-test-secret-0123456789"
PLAN = "open_drawer()\npick_and_place('red_block', 'drawer')\nclose_drawer()\n"

def _config(llm_server: LoopbackLLM, **kw) -> LLMConfig:
    return LLMConfig(base_url=llm_server.url, model="tiny", api_key=KEY, timeout_s=0.3, retries=2, backoff_s=0.01, **kw)


STATE = symbolic_from_layout(seeded_scene(1))  # drawer closed, the red block on the table


def test_a_plan_from_the_chat_endpoint(llm_server):
    llm_server.reply = lambda body: chat(PLAN + STOP)
    plan = LLMPlanner(_config(llm_server)).plan("put the red block in the drawer", STATE)
    assert [s.task for s in plan.steps] == ["open_drawer", "lift_red_block_table", "place_in_drawer", "close_drawer"]
    path, headers, body = llm_server.requests[0]
    assert path == "/v1/chat/completions" and headers["Authorization"] == f"Bearer {KEY}"
    assert body["temperature"] == 0 and body["stop"] == [STOP] and body["model"] == "tiny"
    assert body["messages"][-1]["content"].endswith(f"{state_line(STATE)}\n# put the red block in the drawer.\n")
    assert KEY not in json.dumps(plan.to_dict())


def test_the_completions_endpoint(llm_server):
    llm_server.reply = lambda body: (200, json.dumps({"choices": [{"text": PLAN, "finish_reason": "stop"}]}).encode())
    plan = LLMPlanner(_config(llm_server, endpoint="completions")).plan("put the red block in the drawer", STATE)
    assert len(plan.steps) == 4
    path, _, body = llm_server.requests[0]
    assert path == "/v1/completions" and body["prompt"].startswith("# Robot plans")


def test_a_malformed_answer_is_a_clear_message_without_retries(llm_server):
    llm_server.reply = lambda body: (200, b"<html>not an API</html>")
    with pytest.raises(LLMError, match="not an OpenAI-style chat completion.*<html>") as caught:
        LLMPlanner(_config(llm_server)).plan("tidy up", STATE)
    assert len(llm_server.requests) == 1 and KEY not in str(caught.value)
    llm_server.reply = lambda body: chat("import os\nos.system('ls')")
    with pytest.raises(PlanParseError, match="line 1 of the plan, 'import os'"):
        LLMPlanner(_config(llm_server)).plan("tidy up", STATE)
    llm_server.reply = lambda body: chat("open_drawer()\n" * 5, finish="length")
    with pytest.raises(PlanParseError, match="cut off"):
        LLMPlanner(_config(llm_server)).plan("tidy up", STATE)


def test_a_timeout_is_retried_then_reported(llm_server):
    llm_server.reply = lambda body: None
    started = time.perf_counter()
    with pytest.raises(LLMError, match=r"did not answer after 3 tries \(no answer within 0.3 s\)") as caught:
        LLMPlanner(_config(llm_server)).plan("tidy up", STATE)
    assert len(llm_server.requests) == 3 and time.perf_counter() - started < 5
    assert KEY not in str(caught.value)


def test_server_errors_are_retried_and_refusals_are_not(llm_server):
    llm_server.reply = lambda body: (500, f"internal error, key {KEY}".encode())
    with pytest.raises(LLMError, match="after 3 tries.*HTTP 500") as caught:
        LLMPlanner(_config(llm_server)).plan("tidy up", STATE)
    assert len(llm_server.requests) == 3 and KEY not in str(caught.value)
    answers = iter([(503, b"busy"), chat(PLAN)])
    llm_server.reply = lambda body: next(answers)
    assert len(LLMPlanner(_config(llm_server)).plan("tidy up", STATE).steps) == 4  # the second try answered
    llm_server.requests.clear()
    llm_server.reply = lambda body: (401, f"bad key {KEY}".encode())
    with pytest.raises(LLMError, match="refused the request.*HTTP 401") as caught:
        LLMPlanner(_config(llm_server)).plan("tidy up", STATE)
    assert len(llm_server.requests) == 1 and KEY not in str(caught.value)


def test_the_config_comes_from_the_environment_and_never_shows_the_key():
    env = {"HULC2_LLM_BASE_URL": "http://user:pw@llm.local:8000/v1?key=abc", "OPENAI_BASE_URL": "http://other/v1",
           "OPENAI_MODEL": "gpt-x", "OPENAI_API_KEY": KEY}
    config = LLMConfig.from_env(env, model="mine")
    assert (config.base_url, config.model, config.api_key) == (env["HULC2_LLM_BASE_URL"], "mine", KEY)
    assert KEY not in repr(config)
    assert config.public() == {"base_url": "http://llm.local:8000/v1", "model": "mine", "endpoint": "chat",
                               "api_key": "set"}
    with pytest.raises(LLMError, match="must start with http"):
        LLMConfig(base_url="file:///etc/passwd")
