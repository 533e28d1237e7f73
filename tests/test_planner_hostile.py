"""The planner against hostile answers (issue 23): a server that redirects the key elsewhere, one that trickles
or floods its answer, lone surrogates and look-alike names in a plan, and "Plan it" pressed twice."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from types import SimpleNamespace

import numpy as np
import pytest
import viser
from helpers import free_port, wait_for

from hulc2_app.agent.kinds import AGENT_KINDS
from hulc2_app.planning import llm as llm_planner
from hulc2_app.planning.api import STOP, SkillCall
from hulc2_app.planning.closed_loop import seeded_scene
from hulc2_app.planning.llm import LLMConfig, LLMError, LLMPlanner
from hulc2_app.planning.parser import PlanParseError, parse_plan
from hulc2_app.planning.plan import Plan
from hulc2_app.tasks.symbolic import symbolic_from_layout
from hulc2_app.ui.plan_run import Planned, plan_text

KEY = "sk-hostile-secret-0123456789"
PLAN = "open_drawer()\n" + STOP
STATE = symbolic_from_layout(seeded_scene(1))
TRICKLE_PERIOD_S = 0.2
TRICKLE_MAX_S = 10.0  # the trickling server gives up by itself after this
POLL_S = 0.05  # how soon a test server notices its shutdown


class _Host:
    """A loopback HTTP server whose answer to any request is respond(handler); it records each request's method,
    path and headers."""

    def __init__(self, respond: Callable[[BaseHTTPRequestHandler], None]) -> None:
        self.requests: list[tuple[str, str, dict]] = []
        host = self

        class Handler(BaseHTTPRequestHandler):
            def _any(self) -> None:
                self.rfile.read(int(self.headers.get("Content-Length", 0)))
                host.requests.append((self.command, self.path, dict(self.headers)))
                try:
                    respond(self)
                except OSError:
                    pass  # the client hung up, as it should on a trickle

            do_GET = do_POST = _any  # noqa: N815 - http.server's names

            def log_message(self, *args) -> None:
                pass

        self.http = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.http.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.http.server_address[1]}/v1"
        threading.Thread(target=self.http.serve_forever, args=(POLL_S,), daemon=True).start()


@contextmanager
def _serving(respond: Callable[[BaseHTTPRequestHandler], None]) -> Iterator[_Host]:
    host = _Host(respond)
    try:
        yield host
    finally:
        host.http.shutdown()
        host.http.server_close()


def _answer(handler: BaseHTTPRequestHandler, data: bytes, length: bool = True) -> None:
    handler.send_response(200)
    handler.send_header("Content-Type", "application/json")
    if length:
        handler.send_header("Content-Length", str(len(data)))
    handler.end_headers()
    handler.wfile.write(data)


def _chat(text: str) -> bytes:
    return json.dumps({"choices": [{"message": {"role": "assistant", "content": text}, "finish_reason": "stop"}]}).encode()


def _config(url: str, **kw) -> LLMConfig:
    return LLMConfig(**({"base_url": url, "model": "tiny", "api_key": KEY, "timeout_s": 1.0, "retries": 1,
                         "backoff_s": 0.01} | kw))


# ---------------------------------------------------------------- 1: redirects
@pytest.mark.parametrize("code", [301, 302, 303, 307, 308])
def test_a_redirect_is_refused_so_the_key_never_reaches_another_host(code):
    with _serving(lambda h: _answer(h, _chat(PLAN))) as other:
        target = f"{other.url}/chat/completions?sig=s3cr3t-token"

        def redirect(handler: BaseHTTPRequestHandler) -> None:
            handler.send_response(code)
            handler.send_header("Location", target)
            handler.send_header("Content-Length", "0")
            handler.end_headers()

        with _serving(redirect) as first, pytest.raises(LLMError) as caught:
            LLMPlanner(_config(first.url)).plan("open the drawer", STATE)
        assert other.requests == [], "the request (and its key) went on to the other host"
    message = str(caught.value)
    assert f"redirected to {other.url}/chat/completions" in message and "does not follow redirects" in message
    assert "set the base URL to the final address" in message
    assert KEY not in message and "s3cr3t" not in message
    assert len(first.requests) == 1, "a redirect is not retried"


# ---------------------------------------------------------------- 2: one deadline for the whole answer
def _trickle_body(handler: BaseHTTPRequestHandler) -> None:
    handler.send_response(200)
    handler.send_header("Content-Length", "100000")
    handler.end_headers()
    for _ in range(int(TRICKLE_MAX_S / TRICKLE_PERIOD_S)):
        handler.wfile.write(b" ")
        time.sleep(TRICKLE_PERIOD_S)


def _trickle_headers(handler: BaseHTTPRequestHandler) -> None:
    handler.wfile.write(b"HTTP/1.0 200 OK\r\nX-Slow: ")
    for _ in range(int(TRICKLE_MAX_S / TRICKLE_PERIOD_S)):
        handler.wfile.write(b"a")
        time.sleep(TRICKLE_PERIOD_S)


@pytest.mark.parametrize("trickle", [_trickle_body, _trickle_headers], ids=["body", "headers"])
def test_an_answer_trickled_a_byte_at_a_time_times_out_as_a_whole(trickle):
    with _serving(trickle) as host, pytest.raises(LLMError) as caught:
        config = _config(host.url, timeout_s=1.0, retries=1)
        started = time.monotonic()
        LLMPlanner(config).plan("open the drawer", STATE)
    took = time.monotonic() - started
    assert took < config.timeout_s * (config.retries + 1) + config.backoff_s + 1.0, f"took {took:.1f} s"
    assert "did not answer after 2 tries (no answer within 1 s)" in str(caught.value)
    assert len(host.requests) == 2 and KEY not in str(caught.value)


@pytest.mark.parametrize("length", [True, False], ids=["content-length", "until-close"])
def test_an_answer_over_the_size_limit_is_too_long_not_malformed(monkeypatch, length):
    monkeypatch.setattr(llm_planner, "MAX_ANSWER_BYTES", 1000)
    with _serving(lambda h: _answer(h, _chat("open_drawer()\n# " + "x" * 5000), length)) as host:
        with pytest.raises(LLMError, match=r"too long \(over 1000 bytes\)") as caught:
            LLMPlanner(_config(host.url)).plan("open the drawer", STATE)
    assert "OpenAI-style" not in str(caught.value) and len(host.requests) == 1


def test_an_answer_cut_short_is_retried_and_one_not_in_http_is_reported_at_once():
    def cut(handler: BaseHTTPRequestHandler) -> None:
        handler.send_response(200)
        handler.send_header("Content-Length", "1000")
        handler.end_headers()
        handler.wfile.write(b'{"choices"')

    with _serving(cut) as host, pytest.raises(LLMError, match="after 2 tries.*closed before the answer ended"):
        LLMPlanner(_config(host.url)).plan("open the drawer", STATE)
    with _serving(lambda h: h.wfile.write(b"SSH-2.0-OpenSSH_9.2\r\n")) as host:
        with pytest.raises(LLMError, match=r"did not answer in HTTP \(BadStatusLine: 'SSH-2.0") as caught:
            LLMPlanner(_config(host.url)).plan("open the drawer", STATE)
    assert len(host.requests) == 1 and "check the base URL" in str(caught.value)


def test_an_answer_within_the_limits_still_plans():
    with _serving(lambda h: _answer(h, _chat(PLAN))) as host:
        plan = LLMPlanner(_config(host.url)).plan("open the drawer", STATE)
    assert [s.task for s in plan.steps] == ["open_drawer"]
    assert host.requests[0][2]["Authorization"] == f"Bearer {KEY}"


# ---------------------------------------------------------------- 3: lone surrogates and control characters
@pytest.mark.parametrize(("text", "shown"), [("push_button('\ud800')", "\\ud800(U+D800)"),
                                             ("open_drawer()  # \udfff", "\\udfff(U+DFFF)"),
                                             ("\u202eopen_drawer()", "\\u202e(U+202E)"),
                                             ("open_drawer(\x1b)", "\\x1b(U+001B)")])
def test_a_line_with_a_surrogate_or_control_character_is_refused_naming_it(text, shown):
    with pytest.raises(PlanParseError) as caught:
        parse_plan(f"close_drawer()\n{text}")
    message = str(caught.value)
    assert caught.value.line == 2 and shown in message
    message.encode("utf-8")  # printable as it is: no lone surrogate left in the message


def test_a_surrogate_in_a_model_answer_is_a_plan_error_not_a_traceback():
    with _serving(lambda h: _answer(h, _chat("push_button('\ud800')\n" + STOP))) as host:
        with pytest.raises(PlanParseError, match=r"U\+D800"):
            LLMPlanner(_config(host.url)).plan("turn off the lights", STATE)


def test_the_command_line_reports_a_surrogate_in_the_answer(monkeypatch, capsys):
    from hulc2_app.cli import main

    with _serving(lambda h: _answer(h, _chat("push_button('\ud800')\n" + STOP))) as host:
        monkeypatch.setenv("HULC2_LLM_BASE_URL", host.url)
        monkeypatch.delenv("HULC2_LLM_API_KEY", raising=False)
        assert main(["plan", "turn off the lights", "--backend", "openai"]) == 2
    assert "U+D800" in capsys.readouterr().err


# ---------------------------------------------------------------- 4: look-alike names
def test_a_look_alike_name_is_refused_with_its_code_points():
    with pytest.raises(PlanParseError) as caught:
        parse_plan("\u0441lose_drawer()")  # a Cyrillic es for the c
    assert "\u0441(U+0441)lose_drawer is not a skill of the API" in str(caught.value)
    with pytest.raises(PlanParseError) as caught:
        parse_plan("push_button('r\u0435d')")  # a Cyrillic ie for the e
    assert "unknown color 'r\u0435(U+0435)d'" in str(caught.value)
    with pytest.raises(PlanParseError) as caught:
        parse_plan("push_button(c\u043elor='red')")
    assert "c\u043e(U+043E)lor is not one" in str(caught.value)


# ---------------------------------------------------------------- 5: "Plan it" one request at a time
class _SlowController:
    """The part of AgentController "Plan it" uses: plan() waits for the test to let each request answer."""

    def __init__(self) -> None:
        self.kind = next(iter(AGENT_KINDS))
        self.loop = SimpleNamespace(obs={"rgb_static": np.zeros((8, 8, 3), np.uint8)}, add_listener=lambda f: None)
        self.judge = SimpleNamespace(judge=self._no_judge)
        self.planned = None
        self.asked: list[str] = []
        self.answer = threading.Event()

    @staticmethod
    def _no_judge(text, task):
        raise ValueError("not judged in this test")

    def plan(self, instruction: str, backend: str = "offline") -> Plan:
        self.asked.append(instruction)
        assert self.answer.wait(10), "the test never let the planner answer"
        calls = [SkillCall("push_button", ("red" if len(self.asked) == 1 else "green",))]
        plan = Plan(instruction, backend, "", calls, [])
        self.planned = Planned(instruction, backend, None, plan)  # what the real controller keeps
        return plan

    def check_plan(self, text: str) -> Plan:
        return self.planned.plan


@pytest.mark.filterwarnings("ignore:Queued a GuiUpdateMessage")  # the tab's threads may draw after the server stopped
def test_plan_it_makes_one_plan_at_a_time_and_shows_the_latest(monkeypatch):
    from hulc2_app.ui.agent_tab import AgentTab

    monkeypatch.setattr(AgentTab, "refresh", lambda self: None)  # no status to draw in this test
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    controller = _SlowController()
    tab = AgentTab(server, controller)
    notes: list[str] = []
    client = SimpleNamespace(add_notification=lambda title, body, **kw: notes.append(body))
    button = tab.plan_button

    def press() -> None:
        for callback in button._impl.update_cb:  # as viser calls a click
            callback(viser.GuiEvent(client=client, client_id=0, target=button))

    try:
        press()
        wait_for(lambda: controller.asked, timeout=5, what="the first request")
        assert button.disabled, "the button is disabled while a plan is made"
        press()  # a second press while the first is planning
        assert notes and "being made" in notes[-1]
        controller.answer.set()
        wait_for(lambda: not button.disabled, timeout=5, what="the button enabled again")
        assert controller.asked == [tab.text.value] and tab.plan_box.value == "push_button('red')"
        press()  # once the first is shown, a new press plans again
        wait_for(lambda: tab.plan_box.value == "push_button('green')", timeout=5, what="the second plan")
        assert len(controller.asked) == 2 and tab.plan_box.value == plan_text(controller.planned.plan)
    finally:
        controller.answer.set()
        tab.close()
        server.stop()
