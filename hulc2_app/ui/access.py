"""Who may talk to the app: the holder of a per-launch token, from a page of the app itself.

Without this any web page the user opens could drive the app: browsers let every page open a
websocket to 127.0.0.1, and DNS rebinding lets a public site reach the HTTP side under its own name.
So, as Jupyter does, every request (the page, any file viser serves, the websocket upgrade) must

- be addressed to this machine: a `Host` header naming a loopback address or the bound one, with
  our port (any `Host` with `allow_remote`, e.g. behind a reverse proxy);
- come from the app's own page when it says where it comes from: an `Origin` of http(s)://<such a
  host>:<port> (with `allow_remote`: the `Host` itself). A websocket upgrade must send one (browsers
  always do), so a script outside a browser needs the token *and* an Origin;
- carry the token, as `?token=` in the URL (the URL `serve` prints) or as the cookie the first
  tokened page load sets (HttpOnly, SameSite=Strict), which reloads and the websocket then send.

The checks are pure functions (`check_request`). `start_viser_server` is the one place that wires
them in. viser 1.1.1 answers HTTP and websockets on one port through the `process_request` hook of
`websockets.asyncio.server.serve`: `viser/infra/_infra.py` passes a function that serves the client
build and returns None for websocket upgrades (which websockets then accepts). viser offers no way
to add to it, so while `start_viser_server` constructs the ViserServer it replaces
`websockets.asyncio.server.serve` with a wrapper that puts `check_request` in front of viser's hook
for viser's call only (other callers pass through unchanged), then restores it. It refuses another
viser version and stops the server if the wrapper was never used, so a changed viser fails loudly
instead of serving without access control. A refused request is answered in the handshake, so
viser never sees it: no websocket session, no client handle, no GUI callback.
"""

from __future__ import annotations

import contextlib
import hmac
import io
import ipaddress
import re
import secrets
import threading
from collections.abc import Callable
from dataclasses import dataclass
from http import HTTPStatus
from urllib.parse import parse_qs, urlsplit

import viser
import websockets.asyncio.server
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

VISER_VERSION = "1.1.1"  # the version whose request hook start_viser_server wraps (pyproject pins it)
LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "[::1]")
MIN_TOKEN_LENGTH = 16
_TOKEN_CHARS = re.compile(r"[A-Za-z0-9._~-]+")  # safe in a URL query and a cookie without quoting
_WHAT_TO_DO = "Open the URL that hulc2-app printed, with its ?token=."
_DEFAULT_PORTS = {"http": 80, "https": 443}


def new_token() -> str:
    """A fresh unguessable token for one launch."""
    return secrets.token_urlsafe(32)


def check_token(token: str) -> str:
    """The token if it is long enough not to be guessed and needs no quoting in a URL or a cookie."""
    if len(token) < MIN_TOKEN_LENGTH or not _TOKEN_CHARS.fullmatch(token):
        raise ValueError(f"the token must be at least {MIN_TOKEN_LENGTH} characters from A-Z a-z 0-9 . _ ~ -")
    return token


def url_host(host: str) -> str:
    """A host as a URL or a Host header writes it: lower case, IPv6 addresses bracketed and compressed."""
    host = host.strip().lower()
    bare = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    try:
        address = ipaddress.ip_address(bare)
    except ValueError:
        return host
    return f"[{address.compressed}]" if address.version == 6 else address.compressed


@dataclass(frozen=True)
class AccessPolicy:
    """What a request must show: the token, and (unless allow_remote) an address of this machine."""

    token: str
    port: int
    host: str = "127.0.0.1"  # the address the server is bound to, as given to it
    allow_remote: bool = False

    def __post_init__(self) -> None:
        check_token(self.token)

    @property
    def allowed_hosts(self) -> frozenset[str]:
        """The host names a Host or Origin header may use (as `url_host` writes them)."""
        return frozenset((*LOOPBACK_HOSTS, url_host(self.host)))

    @property
    def cookie_name(self) -> str:
        # Cookies ignore the port: a name per port keeps two apps on one machine from replacing
        # each other's token.
        return f"hulc2_app_token_{self.port}"

    def set_cookie(self) -> str:
        """The Set-Cookie value that lets the browser present the token on reloads and the websocket."""
        return f"{self.cookie_name}={self.token}; Path=/; HttpOnly; SameSite=Strict"


@dataclass(frozen=True)
class Refusal:
    """Why a request is refused: the HTTP status and a short reason for the plain-text answer."""

    status: HTTPStatus
    reason: str

    @property
    def text(self) -> str:
        return f"hulc2-app refused this request: {self.reason}.\n{_WHAT_TO_DO}\n"


def check_request(policy: AccessPolicy, path: str, headers: Headers) -> Refusal | None:
    """None if the request (its path with the query, and its headers) may reach viser, else why not."""
    hosts = headers.get_all("Host")
    host = _authority(hosts[0], default_port=80) if len(hosts) == 1 else None
    if host is None:
        return Refusal(HTTPStatus.FORBIDDEN, "the request has no single valid Host header")
    if not policy.allow_remote and not _is_ours(policy, *host):
        return Refusal(HTTPStatus.FORBIDDEN, f"it is addressed to {hosts[0]!r}, not to this machine's hulc2-app")

    origins = headers.get_all("Origin")
    upgrade = any(value.strip().lower() == "websocket" for value in headers.get_all("Upgrade"))
    if origins or upgrade:
        origin = _origin(origins[0]) if len(origins) == 1 else None
        if origin is None:
            return Refusal(HTTPStatus.FORBIDDEN, "it does not say which page it comes from (Origin)")
        scheme, origin_host, origin_port = origin
        if policy.allow_remote:  # the page must come from where the request goes (the default port per scheme)
            allowed = (origin_host, origin_port) == _authority(hosts[0], _DEFAULT_PORTS[scheme])
        else:
            allowed = _is_ours(policy, origin_host, origin_port)
        if not allowed:
            return Refusal(HTTPStatus.FORBIDDEN, f"a page from {origins[0]} may not use hulc2-app")

    presented = _query_tokens(path) + _cookie_tokens(policy, headers)
    if not presented:
        return Refusal(HTTPStatus.UNAUTHORIZED, "it carries no access token")
    if not any(_same(token, policy.token) for token in presented):
        return Refusal(HTTPStatus.FORBIDDEN, "its access token is not this launch's")
    return None


def carries_query_token(policy: AccessPolicy, path: str) -> bool:
    """Whether the URL itself holds the right token (the answer then sets the cookie)."""
    return any(_same(token, policy.token) for token in _query_tokens(path))


def _authority(value: str, default_port: int) -> tuple[str, int] | None:
    """'[::1]:8080' -> ('[::1]', 8080), 'LocalHost' -> ('localhost', default_port); None if malformed."""
    value = value.strip()
    if value.startswith("["):
        end = value.find("]")
        if end < 0 or not _is_ipv6(value[1:end]):
            return None
        name, rest = value[: end + 1], value[end + 1 :]
    else:
        name, colon, port = value.partition(":")
        rest = colon + port
    if not name or "@" in name or "/" in name:
        return None
    if not rest:
        return url_host(name), default_port
    digits = rest[1:]
    if not rest.startswith(":") or not (digits.isascii() and digits.isdigit()) or int(digits) > 65535:
        return None
    return url_host(name), int(digits)


def _is_ipv6(text: str) -> bool:
    try:
        return ipaddress.ip_address(text).version == 6
    except ValueError:
        return False


def _origin(value: str) -> tuple[str, str, int] | None:
    """'http://127.0.0.1:8080' -> ('http', '127.0.0.1', 8080); None for 'null' or anything malformed."""
    scheme, sep, authority = value.strip().partition("://")
    scheme = scheme.lower()
    if not sep or scheme not in _DEFAULT_PORTS:
        return None
    parsed = _authority(authority, _DEFAULT_PORTS[scheme])
    return None if parsed is None else (scheme, *parsed)


def _is_ours(policy: AccessPolicy, host: str, port: int) -> bool:
    return host in policy.allowed_hosts and port == policy.port


def _query_tokens(path: str) -> list[str]:
    return parse_qs(urlsplit(path).query, keep_blank_values=True).get("token", [])


def _cookie_tokens(policy: AccessPolicy, headers: Headers) -> list[str]:
    tokens = []
    for header in headers.get_all("Cookie"):
        for pair in header.split(";"):
            name, _, value = pair.strip().partition("=")
            if name == policy.cookie_name:
                tokens.append(value.strip('"'))
    return tokens


def _same(presented: str, token: str) -> bool:
    # Constant time, so the answer's timing does not reveal how much of a guess was right.
    return hmac.compare_digest(presented.encode(), token.encode())


# ------------------------------------------------------------------ wiring into viser
ProcessRequest = Callable[[websockets.asyncio.server.ServerConnection, Request], Response | None]
_patch_lock = threading.Lock()  # one ViserServer under construction at a time sees the wrapper


def start_viser_server(policy: AccessPolicy, **kwargs) -> viser.ViserServer:
    """A ViserServer on policy's host and port that answers only requests `check_request` lets through.

    kwargs go to ViserServer (label, verbose).
    """
    if viser.__version__ != VISER_VERSION:
        raise RuntimeError(f"hulc2-app's access control is written for viser {VISER_VERSION}, but viser "
                           f"{viser.__version__} is installed; reinstall hulc2-app (pip install -e .)")
    original = websockets.asyncio.server.serve
    wrapped: list[bool] = []

    def serve(handler, *args, process_request: ProcessRequest | None = None, **serve_kwargs):
        if getattr(handler, "__module__", None) == "viser.infra._infra":
            process_request = _guard(policy, process_request)
            wrapped.append(True)
        return original(handler, *args, process_request=process_request, **serve_kwargs)

    # viser prints its own box with the URL, without the token: opening it would only show the refusal,
    # so it is kept off the terminal (`serve` prints the URL to open).
    with _patch_lock, contextlib.redirect_stdout(io.StringIO()):
        websockets.asyncio.server.serve = serve
        try:
            server = viser.ViserServer(host=policy.host, port=policy.port, **kwargs)
        finally:
            websockets.asyncio.server.serve = original
    if not wrapped:
        server.stop()
        raise RuntimeError(f"viser {viser.__version__} no longer starts its server through "
                           "websockets.asyncio.server.serve; hulc2-app cannot guard it, so it does not serve")
    return server


def _guard(policy: AccessPolicy, inner: ProcessRequest | None) -> ProcessRequest:
    """viser's request hook behind `check_request`; refused requests never reach it."""

    def process_request(connection: websockets.asyncio.server.ServerConnection, request: Request) -> Response | None:
        refusal = check_request(policy, request.path, request.headers)
        if refusal is not None:
            return connection.respond(refusal.status, refusal.text)
        response = inner(connection, request) if inner is not None else None
        if response is not None:  # an HTTP answer; None lets the websocket handshake go on
            # Another loopback port is the same *site*, so its page would get the cookie in a frame
            # of ours and could lure clicks onto it: no page may frame the app.
            response.headers["Content-Security-Policy"] = "frame-ancestors 'none'"
            response.headers["X-Frame-Options"] = "DENY"
            response.headers["Referrer-Policy"] = "no-referrer"  # the page's URL holds the token
            if carries_query_token(policy, request.path):
                response.headers["Set-Cookie"] = policy.set_cookie()
        return response

    return process_request
