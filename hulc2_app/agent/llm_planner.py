"""Plans from a language model behind an OpenAI-compatible HTTP API (llama.cpp's server, Ollama, vLLM, OpenAI).

The HULC++ paper's few-shot prompt (agent/plan_prompt.py) is sent at temperature 0 with the stop marker, to
the chat endpoint (`/chat/completions`) or the plain completions endpoint (`/completions`); the answer goes
through the same whitelist parser as any plan (agent/plan_parser.py) and is never executed. Requests time out
and are retried a bounded number of times when the server is unreachable, times out or answers 429/5xx;
other refusals and malformed answers are reported at once. The API key is only ever put in the request's
Authorization header: it is not logged, not part of a plan or a result, and removed from any message.
"""

from __future__ import annotations

import json
import os
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Literal

from hulc2_app.agent.plan_prompt import build_prompt
from hulc2_app.agent.planner import Plan, checked_instruction, plan_from_text
from hulc2_app.agent.skills_api import STOP, PlanError
from hulc2_app.tasks.symbolic import SymbolicState

SYSTEM = ("You write robot plans. Continue the last block of the user's text: one skill call per line, as in "
          f"the examples, then the line {STOP!r}. Write nothing else.")
MAX_ANSWER_BYTES = 1_000_000
# environment variables, ours first, then the OpenAI client's
ENV = {"base_url": ("HULC2_LLM_BASE_URL", "OPENAI_BASE_URL"), "model": ("HULC2_LLM_MODEL", "OPENAI_MODEL"),
       "api_key": ("HULC2_LLM_API_KEY", "OPENAI_API_KEY"), "endpoint": ("HULC2_LLM_ENDPOINT",)}


class LLMError(PlanError):
    """The language model could not be asked, or its answer was not a completion; the message says which."""


@dataclass(frozen=True)
class LLMConfig:
    """Where the model is and how it is asked."""

    base_url: str = "http://127.0.0.1:8080/v1"  # llama.cpp's server; Ollama: http://127.0.0.1:11434/v1
    model: str = "default"  # llama.cpp serves whatever it loaded under any name; others need theirs
    api_key: str = field(default="", repr=False)  # sent as a bearer token, nowhere else
    endpoint: Literal["chat", "completions"] = "chat"
    timeout_s: float = 60.0
    retries: int = 2  # tries after the first, for timeouts, unreachable servers, 429 and 5xx
    backoff_s: float = 1.0  # wait before the first retry, doubled for each next one
    max_tokens: int = 256  # a plan of 30 calls fits; more means the model does not stop

    def __post_init__(self) -> None:
        if self.endpoint not in ("chat", "completions"):
            raise LLMError(f"the language model endpoint must be 'chat' or 'completions', not {self.endpoint!r}")
        if urllib.parse.urlsplit(self.base_url).scheme not in ("http", "https"):
            raise LLMError(f"the language model's base URL must start with http:// or https://, not "
                           f"{_public(self.base_url)!r}")
        if self.timeout_s <= 0 or self.retries < 0 or self.max_tokens < 1:
            raise LLMError("the language model's timeout and token limit must be positive and its retries not negative")

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, **overrides) -> LLMConfig:
        """The defaults, then the environment (HULC2_LLM_* before OPENAI_*), then the overrides that are not None."""
        environ = os.environ if environ is None else environ
        values = {}
        for key, names in ENV.items():
            value = next((environ[n] for n in names if environ.get(n)), None)
            if value is not None:
                values[key] = value
        values |= {k: v for k, v in overrides.items() if v is not None}
        return replace(cls(), **values)

    def public(self) -> dict:
        """What may be shown or stored (never the key)."""
        return {"base_url": _public(self.base_url), "model": self.model, "endpoint": self.endpoint,
                "api_key": "set" if self.api_key else "none"}


def _public(url: str) -> str:
    """The URL without user info, query or fragment (where keys sometimes ride)."""
    parts = urllib.parse.urlsplit(url)
    host = parts.hostname or ""
    netloc = f"{host}:{parts.port}" if parts.port else host
    return urllib.parse.urlunsplit((parts.scheme, netloc, parts.path, "", ""))


@dataclass(frozen=True)
class Completion:
    text: str
    truncated: bool  # the model stopped at max_tokens


class LLMClient:
    """One OpenAI-compatible server: complete(prompt) -> Completion, with timeouts and bounded retries."""

    def __init__(self, config: LLMConfig) -> None:
        self.config = config

    def complete(self, prompt: str) -> Completion:
        c = self.config
        body: dict = {"model": c.model, "temperature": 0, "max_tokens": c.max_tokens, "stop": [STOP]}
        if c.endpoint == "chat":
            body["messages"] = [{"role": "system", "content": SYSTEM}, {"role": "user", "content": prompt}]
        else:
            body["prompt"] = prompt
        url = c.base_url.rstrip("/") + ("/chat/completions" if c.endpoint == "chat" else "/completions")
        answer = self._post(url, json.dumps(body).encode())
        return self._read(answer)

    def _post(self, url: str, data: bytes) -> bytes:
        c = self.config
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if c.api_key:
            headers["Authorization"] = f"Bearer {c.api_key}"
        where = _public(c.base_url)
        problem = ""
        for attempt in range(c.retries + 1):
            if attempt:
                time.sleep(c.backoff_s * 2 ** (attempt - 1))
            try:
                with urllib.request.urlopen(urllib.request.Request(url, data, headers, method="POST"),
                                            timeout=c.timeout_s) as response:
                    return response.read(MAX_ANSWER_BYTES)
            except urllib.error.HTTPError as exc:
                detail = self._redact(exc.read(300).decode("utf-8", "replace").strip())
                problem = f"HTTP {exc.code}{': ' + detail if detail else ''}"
                if exc.code != 429 and exc.code < 500:
                    raise LLMError(f"the language model at {where} refused the request ({problem}); check its "
                                   "model name and key") from None
            except TimeoutError:
                problem = f"no answer within {c.timeout_s:g} s"
            except urllib.error.URLError as exc:
                reason = exc.reason
                problem = (f"no answer within {c.timeout_s:g} s" if isinstance(reason, TimeoutError)
                           else self._redact(f"cannot connect: {reason}"))
            except (ConnectionError, OSError) as exc:
                problem = self._redact(f"the connection failed: {exc}")
        tries = c.retries + 1
        raise LLMError(f"the language model at {where} did not answer after {tries} tr{'ies' if tries > 1 else 'y'} "
                       f"({problem}); check that its server runs at that address")

    def _read(self, answer: bytes) -> Completion:
        where = _public(self.config.base_url)
        try:
            choice = json.loads(answer)["choices"][0]
            if self.config.endpoint == "chat":
                text = choice["message"]["content"]
            else:
                text = choice["text"]
            if not isinstance(text, str):
                raise TypeError
        except (ValueError, KeyError, IndexError, TypeError):
            shown = self._redact(answer[:120].decode("utf-8", "replace"))
            raise LLMError(f"the answer of the language model at {where} is not an OpenAI-style "
                           f"{self.config.endpoint} completion (it began {shown!r}); check the base URL and the "
                           "endpoint") from None
        return Completion(text, choice.get("finish_reason") == "length")

    def _redact(self, text: str) -> str:
        return text.replace(self.config.api_key, "***") if self.config.api_key else text


class LLMPlanner:
    """The planner that asks a language model (the 'openai' backend)."""

    name = "openai"

    def __init__(self, config: LLMConfig, client: LLMClient | None = None) -> None:
        self.config = config
        self.client = client if client is not None else LLMClient(config)

    def plan(self, instruction: str, state: SymbolicState) -> Plan:
        instruction = checked_instruction(instruction)
        completion = self.client.complete(build_prompt(instruction, state))
        return plan_from_text(instruction, completion.text, state, self.name, complete=not completion.truncated)

    def replan(self, plan: Plan, failed: int, state: SymbolicState) -> Plan:
        """The model asked again from the state now (calls whose effect holds by now are skipped)."""
        return self.plan(plan.instruction, state)

    def unfinished(self, plan: Plan, state: SymbolicState) -> Plan:
        """Nothing: a model's plan says no goals to check the end state against."""
        return Plan(plan.instruction, self.name, plan.state_line, [], [])
