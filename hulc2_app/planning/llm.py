"""Plans from a language model behind an OpenAI-compatible HTTP API (llama.cpp's server, Ollama, vLLM, OpenAI).

The HULC++ paper's few-shot prompt (planning/prompt.py) is sent at temperature 0 with the stop marker, to
the chat endpoint (`/chat/completions`) or the plain completions endpoint (`/completions`); the answer goes
through the same whitelist parser as any plan (planning/parser.py) and is never executed. Each try has one
deadline for the whole answer (connecting, the status line, headers and body: a server trickling a byte at a
time ends there too; only a TLS handshake is bounded per read) and a size limit; tries are retried a bounded
number of times when the server is unreachable, times out or answers 429/5xx; other refusals and malformed
answers are reported at once. The API key is only ever put in the request's Authorization header: it is not
logged, not part of a plan or a result, and removed from any message. Redirects are never followed (urllib
would send the request, key included, on to whatever host the server names): the user sets the base URL to
the final address instead.
"""

from __future__ import annotations

import functools
import http.client
import io
import json
import os
import socket
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Literal

from hulc2_app.planning.api import STOP, PlanError
from hulc2_app.planning.plan import Plan, checked_instruction, plan_from_text
from hulc2_app.planning.prompt import build_prompt
from hulc2_app.tasks.symbolic import SymbolicState

SYSTEM = ("You write robot plans. Continue the last block of the user's text: one skill call per line, as in "
          f"the examples, then the line {STOP!r}. Write nothing else.")
MAX_ANSWER_BYTES = 1_000_000  # a plan is a few hundred bytes; a chat answer's JSON wraps it in a few more
REFUSED_DETAIL_CHARS = 300  # of a refusal's body, shown in its message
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
        parts = _parts(self.base_url)
        if parts is None or parts.scheme not in ("http", "https") or not parts.hostname:
            raise LLMError(f"the language model's base URL must start with http:// or https:// and name a host "
                           f"(like {LLMConfig.base_url}), not {_public(self.base_url)!r}")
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


def _parts(url: str) -> urllib.parse.SplitResult | None:
    """The URL's parts, None if it cannot be one (a port that is not a number, a broken IPv6 address)."""
    try:
        parts = urllib.parse.urlsplit(url)
        parts.port  # noqa: B018 - raises ValueError for a port that is not a number
    except ValueError:
        return None
    return parts


def _public(url: str) -> str:
    """The URL without user info, query or fragment (where keys sometimes ride)."""
    parts = _parts(url)
    if parts is None:
        return "(an invalid address)"
    host = parts.hostname or ""
    netloc = f"{host}:{parts.port}" if parts.port else host
    return urllib.parse.urlunsplit((parts.scheme, netloc, parts.path, "", ""))


class _RefuseRedirects(urllib.request.HTTPRedirectHandler):
    """Follows no redirect: urllib would send the request again to the new address, Authorization header (the
    key) included, whatever host that is. The 3xx answer reaches the caller as an HTTPError."""

    def redirect_request(self, req, fp, code, msg, headers, newurl) -> None:
        return None


class _DeadlineReader(io.RawIOBase):
    """A response's socket read until a deadline: each read waits only for the time left, so an answer trickled
    a byte at a time ends at the deadline as one that never comes does (a socket timeout alone is per read)."""

    def __init__(self, raw: io.RawIOBase, sock: socket.socket, deadline: float) -> None:
        super().__init__()
        self._raw, self._sock, self._deadline = raw, sock, deadline

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int | None:
        left = self._deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("the answer did not end before the deadline")
        self._sock.settimeout(left)
        return self._raw.readinto(buffer)

    def close(self) -> None:
        self._raw.close()  # the socket's makefile: it keeps the socket open until the answer is read
        super().close()


class _DeadlineResponse(http.client.HTTPResponse):
    """An HTTP response whose status line, headers and body are all read before one deadline."""

    def __init__(self, sock: socket.socket, *args, deadline: float, **kwargs) -> None:
        super().__init__(sock, *args, **kwargs)
        self.fp = io.BufferedReader(_DeadlineReader(self.fp.detach(), sock, deadline))


class _Deadline:
    """An HTTP(S) connection whose response is read before the deadline it is made with."""

    def __init__(self, *args, deadline: float, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.response_class = functools.partial(_DeadlineResponse, deadline=deadline)


class _DeadlineHTTP(_Deadline, http.client.HTTPConnection):
    pass


class _DeadlineHTTPS(_Deadline, http.client.HTTPSConnection):
    pass


def _opener(deadline: float) -> urllib.request.OpenerDirector:
    """urllib's opener (proxies from the environment as usual) that follows no redirect and reads each answer
    before the deadline (connecting and the TLS handshake are bounded by the timeout for each of their reads)."""

    class HTTP(urllib.request.HTTPHandler):
        def http_open(self, req):
            return self.do_open(_DeadlineHTTP, req, deadline=deadline)

    class HTTPS(urllib.request.HTTPSHandler):
        def https_open(self, req):
            return self.do_open(_DeadlineHTTPS, req, context=self._context, deadline=deadline)

    return urllib.request.build_opener(_RefuseRedirects, HTTP, HTTPS)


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
            deadline = time.monotonic() + c.timeout_s
            try:
                with _opener(deadline).open(urllib.request.Request(url, data, headers, method="POST"),
                                            timeout=c.timeout_s) as response:
                    answer = response.read(MAX_ANSWER_BYTES + 1)
                    if response.length and len(answer) <= MAX_ANSWER_BYTES:  # read(n) stops short where read() raises
                        raise http.client.IncompleteRead(answer, response.length)
            except urllib.error.HTTPError as exc:
                if 300 <= exc.code < 400:
                    raise self._redirected(url, exc) from None
                detail = self._detail(exc)
                problem = f"HTTP {exc.code}{': ' + detail if detail else ''}"
                if exc.code != 429 and exc.code < 500:
                    raise LLMError(f"the language model at {where} refused the request ({problem}); check its "
                                   "model name and key") from None
            except http.client.IncompleteRead:
                problem = "the connection closed before the answer ended"
            except http.client.HTTPException as exc:  # not HTTP at all (a wrong port), or broken headers
                shown = self._redact(str(exc))[:REFUSED_DETAIL_CHARS]
                raise LLMError(f"the language model at {where} did not answer in HTTP ({type(exc).__name__}: "
                               f"{shown!r}); check the base URL") from None
            except TimeoutError:
                problem = f"no answer within {c.timeout_s:g} s"
            except urllib.error.URLError as exc:
                reason = exc.reason
                problem = (f"no answer within {c.timeout_s:g} s" if isinstance(reason, TimeoutError)
                           else self._redact(f"cannot connect: {reason}"))
            except (ConnectionError, OSError) as exc:
                problem = self._redact(f"the connection failed: {exc}")
            else:
                if len(answer) > MAX_ANSWER_BYTES:
                    raise LLMError(f"the answer of the language model at {where} is too long (over "
                                   f"{MAX_ANSWER_BYTES} bytes); no plan is that long: check the base URL and the "
                                   "endpoint")
                return answer
        tries = c.retries + 1
        raise LLMError(f"the language model at {where} did not answer after {tries} tr{'ies' if tries > 1 else 'y'} "
                       f"({problem}); check that its server runs at that address")

    def _redirected(self, url: str, exc: urllib.error.HTTPError) -> LLMError:
        """Why a redirect is not followed, and where it pointed (without user info or query, where keys ride)."""
        location = exc.headers.get("Location") if exc.headers is not None else None
        try:
            target = self._redact(_public(urllib.parse.urljoin(url, location))) if location else "an address it did not give"
        except ValueError:  # a Location that is no URL
            target = "an invalid address"
        return LLMError(f"the language model at {_public(self.config.base_url)} redirected to {target} "
                        f"(HTTP {exc.code}); the app does not follow redirects with the key, so set the base URL "
                        "to the final address")

    def _detail(self, exc: urllib.error.HTTPError) -> str:
        """The start of a refusal's body, if it comes before the deadline (else nothing: the status says enough)."""
        try:
            return self._redact(exc.read(REFUSED_DETAIL_CHARS).decode("utf-8", "replace").strip())
        except (OSError, http.client.HTTPException):
            return ""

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
