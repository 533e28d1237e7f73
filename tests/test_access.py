"""Only the holder of the launch's token, on a page of the app itself, can reach the app.

The policy's pure checks first; then a real App attacked the way the issue's pages did (a websocket
from another origin, without the token, under a rebinding Host name; plain HTTP likewise), each
refusal checked to change nothing; then `hulc2-app serve` on IPv6 loopback and its error messages.
"""

from __future__ import annotations

import http.client
import os
import signal
import socket
import subprocess
import sys
import time
from http import HTTPStatus

import msgspec
import pytest
import viser
from helpers import free_port, wait_for
from helpers.browser import served_app
from viser import _messages
from websockets.datastructures import Headers
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from hulc2_app.cli import main
from hulc2_app.ui.access import AccessPolicy, carries_query_token, check_request, check_token

TOKEN = "test-token-0123456789abcdef"
PROTOCOL = f"viser-v{viser.__version__}"  # what viser's client asks for
POLICY = AccessPolicy(TOKEN, 8080)


def _check(policy: AccessPolicy = POLICY, path: str = f"/?token={TOKEN}", **headers: str | list[str]):
    """check_request for a request with these headers (underscores for dashes; a list repeats one)."""
    pairs = [("Host", "127.0.0.1:8080")] if "Host" not in headers else []
    for name, value in headers.items():
        pairs += [(name.replace("_", "-"), v) for v in (value if isinstance(value, list) else [value])]
    return check_request(policy, path, Headers(pairs))


# ------------------------------------------------------------------ the policy
@pytest.mark.parametrize("host", ["127.0.0.1:8080", "localhost:8080", "LocalHost:8080", "[::1]:8080",
                                  "[0:0:0:0:0:0:0:1]:8080"])
def test_loopback_host_headers_on_our_port_pass(host):
    assert _check(Host=host) is None


@pytest.mark.parametrize("host", ["evil.example:8080", "evil.example", "127.0.0.1:8081", "127.0.0.1", "[::1]",
                                  "[::1]:80", "127.0.0.1:8080@evil.example", "[evil]:8080", "localhost.:8080",
                                  "127.0.0.2:8080", "", ["127.0.0.1:8080", "evil.example:8080"]])
def test_other_host_headers_are_refused(host):
    refusal = _check(Host=host)
    assert refusal is not None and refusal.status == HTTPStatus.FORBIDDEN
    assert "Open the URL that hulc2-app printed, with its ?token=" in refusal.text


def test_the_bound_address_is_allowed_too():
    assert _check(AccessPolicy(TOKEN, 8080, host="::1"), Host="[::1]:8080") is None
    lan = AccessPolicy(TOKEN, 8080, host="192.168.1.5")
    assert _check(lan, Host="192.168.1.5:8080") is None
    assert _check(lan, Host="192.168.1.6:8080").status == HTTPStatus.FORBIDDEN
    assert _check(lan, Host="192.168.1.5:8080", Origin="http://192.168.1.5:8080", Upgrade="websocket") is None


@pytest.mark.parametrize("origin", ["http://127.0.0.1:8080", "https://localhost:8080", "HTTP://LocalHost:8080",
                                    "http://[::1]:8080"])
def test_websocket_from_our_own_page_passes(origin):
    assert _check(Origin=origin, Upgrade="websocket") is None


@pytest.mark.parametrize("origin", [None, "null", "http://127.0.0.1:8081", "http://127.0.0.1", "https://evil.example",
                                    "http://evil.example:8080", "ftp://127.0.0.1:8080", "http://127.0.0.1:8080/x",
                                    ["http://127.0.0.1:8080", "https://evil.example"]])
def test_websocket_from_any_other_page_or_without_origin_is_refused(origin):
    headers = {"Upgrade": "WebSocket"} | ({} if origin is None else {"Origin": origin})
    refusal = _check(**headers)
    assert refusal is not None and refusal.status == HTTPStatus.FORBIDDEN


def test_http_without_origin_passes_and_with_a_foreign_origin_is_refused():
    assert _check() is None
    assert _check(Origin="http://127.0.0.1:8080") is None
    assert _check(Origin="http://127.0.0.1:9999").status == HTTPStatus.FORBIDDEN


def test_the_token_comes_in_the_query_or_the_port_named_cookie_and_must_match():
    assert _check(path="/").status == HTTPStatus.UNAUTHORIZED
    assert _check(path="/", Cookie=f"theme=dark; hulc2_app_token_8080={TOKEN}") is None
    assert _check(path="/assets/app.js", Cookie=f"hulc2_app_token_8080={TOKEN}") is None
    assert _check(path="/", Cookie=f"hulc2_app_token_9090={TOKEN}").status == HTTPStatus.UNAUTHORIZED
    for wrong in ("/?token=", "/?token=" + TOKEN[:-1], "/?token=" + TOKEN + "x", "/?token=%C3%A9t%C3%A9"):
        assert _check(path=wrong).status == HTTPStatus.FORBIDDEN, wrong
    assert _check(path="/", Cookie="hulc2_app_token_8080=guess").status == HTTPStatus.FORBIDDEN
    assert _check(path=f"/?darkMode&token={TOKEN}", Origin="http://localhost:8080", Upgrade="websocket") is None
    assert carries_query_token(POLICY, f"/?token={TOKEN}") and not carries_query_token(POLICY, "/")


def test_allow_remote_takes_any_host_but_the_origin_must_match_it_and_the_token_still_counts():
    remote = AccessPolicy(TOKEN, 8080, host="0.0.0.0", allow_remote=True)
    assert _check(remote, Host="robot-lab.example:8080") is None
    assert _check(remote, Host="robot-lab.example", Origin="https://robot-lab.example", Upgrade="websocket") is None
    assert _check(remote, Host="robot-lab.example:8080", Origin="http://robot-lab.example:8080",
                  Upgrade="websocket") is None
    assert _check(remote, Host="robot-lab.example:8080", Origin="https://evil.example",
                  Upgrade="websocket").status == HTTPStatus.FORBIDDEN
    assert _check(remote, Host="robot-lab.example:8080", Upgrade="websocket").status == HTTPStatus.FORBIDDEN
    assert _check(remote, path="/", Host="robot-lab.example:8080").status == HTTPStatus.UNAUTHORIZED


@pytest.mark.parametrize("token", ["", "short", "x" * 15, "a token with spaces", "semi;colon-0123456789", "é" * 20])
def test_unusable_tokens_are_refused(token):
    with pytest.raises(ValueError, match="at least 16"):
        check_token(token)
    with pytest.raises(ValueError):
        AccessPolicy(token, 8080)


# ------------------------------------------------------------------ a real app, attacked
@pytest.fixture(scope="module")
def app(tmp_path_factory):
    folder = tmp_path_factory.mktemp("access")
    with served_app(folder, recordings=str(folder), token=TOKEN) as app:
        yield app


@pytest.fixture(scope="module")
def window(app):
    """An annotation that must survive every refused connection."""
    store = app.controller.store
    store.register_recording("rec-access", app.controller.recordings_dir / "rec-access.mcap", 100, 15.0)
    return store.add("rec-access", 0, 20, "lift the red block")


def _state(app) -> tuple:
    return len(app.server.get_clients()), app.controller.teleop.loop.gripper, [w.id for w in app.controller.store.windows()]


def _send(ws, message: _messages.Message) -> None:
    ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))


def _drive(app, *, path: str = f"/?token={TOKEN}", origin: str | None = "own", host: str | None = None,
           cookie: str | None = None) -> int | None:
    """Open viser's websocket as a page would and, once in, do what the issue's page did: become a
    client (a camera message) and press "Close gripper". The HTTP status if refused, None if let in."""
    port = app.policy.port
    origin = f"http://127.0.0.1:{port}" if origin == "own" else origin
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    try:
        with connect(f"ws://{host or f'127.0.0.1:{port}'}{path}", sock=sock, origin=origin,
                     additional_headers={"Cookie": cookie} if cookie else None,
                     subprotocols=[PROTOCOL], max_size=None, open_timeout=10) as ws:  # the scene is big
            _send(ws, _messages.ViewerCameraMessage((1.0, 0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 1.0, 0.01, 100.0,
                                                    480, 640, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)))
            assert wait_for(lambda: len(app.server.get_clients()) > 0), "the server never registered the client"
            _send(ws, _messages.GuiUpdateMessage(app.teleop.gripper_button._impl.uuid, {"value": True}))
            wait_for(lambda: app.controller.teleop.loop.gripper < 0, timeout=5)
    except InvalidStatus as exc:
        return exc.response.status_code
    finally:
        sock.close()
    return None


@pytest.mark.parametrize("attack", [
    dict(origin="http://127.0.0.1:{other}"),  # another loopback port (another local web server's page)
    dict(origin="https://evil.example"),  # a public site
    dict(origin="null"),  # a sandboxed frame or a file:// page
    dict(origin=None),  # not a browser, or one hiding where it comes from
    dict(path="/"),  # the right page, without the token
    dict(path="/?token=wrong-token-0123456789"),
    dict(path="/", cookie="hulc2_app_token_{port}=wrong-token-0123456789"),
    dict(host="evil.example:{port}"),  # DNS rebinding: a public name that now points at 127.0.0.1
])
def test_websockets_from_other_pages_without_the_token_or_under_another_name_change_nothing(app, window, attack):
    port = app.policy.port
    attack = {key: value.format(port=port, other=port + 1) if isinstance(value, str) else value
              for key, value in attack.items()}
    before = _state(app)
    assert before[1] > 0 and window.id in before[2]
    status = _drive(app, **attack)
    assert status in (HTTPStatus.UNAUTHORIZED, HTTPStatus.FORBIDDEN), f"{attack} got in"
    time.sleep(0.3)  # a callback that slipped through would run by now
    assert _state(app) == before


def test_the_tokened_websocket_from_our_own_page_works(app):
    """The attacks above would have worked: this connection does what they tried."""
    assert _drive(app) is None
    assert app.controller.teleop.loop.gripper < 0, "the gripper button press did not arrive"
    assert wait_for(lambda: len(app.server.get_clients()) == 0)
    app.controller.teleop.set_gripper(True)
    port = app.policy.port
    assert _drive(app, path="/", cookie=f"hulc2_app_token_{port}={TOKEN}", origin=f"http://localhost:{port}") is None
    assert wait_for(lambda: len(app.server.get_clients()) == 0)
    app.controller.teleop.set_gripper(True)


def _get(app, path: str, **headers: str) -> http.client.HTTPResponse:
    connection = http.client.HTTPConnection("127.0.0.1", app.policy.port, timeout=10)
    connection.request("GET", path, headers={key.replace("_", "-"): value for key, value in headers.items()})
    response = connection.getresponse()
    response.body = response.read()
    connection.close()
    return response


def test_http_needs_the_token_and_our_host_and_sets_the_cookie(app):
    port = app.policy.port
    assert app.url == f"http://127.0.0.1:{port}/?token={TOKEN}"
    page = _get(app, f"/?token={TOKEN}")
    assert page.status == 200 and b"<html" in page.body
    cookie = page.getheader("Set-Cookie")
    assert cookie.startswith(f"hulc2_app_token_{port}={TOKEN};")
    assert {"HttpOnly", "SameSite=Strict", "Path=/"} <= {part.strip() for part in cookie.split(";")}
    assert page.getheader("Content-Security-Policy") == "frame-ancestors 'none'"
    assert _get(app, "/", Cookie=f"hulc2_app_token_{port}={TOKEN}").status == 200

    refused = _get(app, "/")
    assert refused.status == 401 and b"Open the URL that hulc2-app printed, with its ?token=" in refused.body
    assert refused.getheader("Set-Cookie") is None
    for path in ("/index.html", "/assets/index.js", "/favicon.ico", "/../../etc/passwd"):
        assert _get(app, path).status == 401, path
    assert _get(app, "/index.html", Cookie=f"hulc2_app_token_{port}={TOKEN}").status == 200
    for path in ("/../../etc/passwd", "/..%2f..%2fetc%2fpasswd", "/assets/../../../pyproject.toml"):
        assert _get(app, f"{path}?token={TOKEN}").status == 404, path  # with the token, still nothing outside
    assert _get(app, f"/?token={TOKEN}", Host="evil.example").status == 403
    assert _get(app, f"/?token={TOKEN}", Host=f"evil.example:{port}").status == 403
    assert _get(app, f"/?token={TOKEN}", Origin="https://evil.example").status == 403
    assert _get(app, "/?token=wrong-token-0123456789").status == 403


# ------------------------------------------------------------------ `hulc2-app serve`
def _has_ipv6_loopback() -> bool:
    try:
        with socket.socket(socket.AF_INET6) as s:
            s.bind(("::1", 0))
        return True
    except OSError:
        return False


@pytest.mark.skipif(not _has_ipv6_loopback(), reason="this machine has no IPv6 loopback")
def test_serve_on_ipv6_loopback_answers_there_with_the_token(tmp_path):
    with socket.socket(socket.AF_INET6) as s:
        s.bind(("::1", 0))
        port = s.getsockname()[1]
    log = tmp_path / "serve.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "hulc2_app.cli", "serve", "--host", "::1", "--port", str(port),
                                 "--headless", "--recordings", str(tmp_path / "rec"), "--models", str(tmp_path / "models"),
                                 "--token", TOKEN], stdout=out, stderr=subprocess.STDOUT,
                                env=os.environ | {"MUJOCO_GL": "egl"})
    try:
        url = f"http://[::1]:{port}/?token={TOKEN}"
        assert wait_for(lambda: url in log.read_text() or proc.poll() is not None, timeout=180), log.read_text()
        assert proc.poll() is None, log.read_text()
        connection = http.client.HTTPConnection("::1", port, timeout=10)
        connection.request("GET", f"/?token={TOKEN}")
        answer = connection.getresponse()
        assert answer.status == 200 and b"<html" in answer.read()
        connection.close()
        connection = http.client.HTTPConnection("::1", port, timeout=10)
        connection.request("GET", "/")
        assert connection.getresponse().status == 401
        connection.close()
        with connect(f"ws://[::1]:{port}/?token={TOKEN}", origin=f"http://[::1]:{port}",
                     subprotocols=[PROTOCOL], max_size=None, open_timeout=10) as ws:
            assert ws.recv(timeout=10)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_serve_refuses_bad_tokens_and_hosts_in_one_line(capsys):
    for args, message in ((["--token", "short"], "--token: the token must be at least 16"),
                          (["--token", ""], "--token: the token must be at least 16"),
                          (["--host", "::"], "--host :: listens beyond this machine; add --allow-remote"),
                          (["--host", "no-such-host.invalid"], "cannot resolve --host no-such-host.invalid")):
        assert main(["serve", "--headless", *args]) == 2, args
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1 and "Traceback" not in err, err


def test_only_a_port_that_cannot_be_had_is_reported_as_one(tmp_path, capsys):
    with socket.create_server(("127.0.0.1", 0)) as busy:
        port = busy.getsockname()[1]
        out = subprocess.run([sys.executable, "-m", "hulc2_app.cli", "serve", "--headless", "--port", str(port),
                              "--recordings", str(tmp_path / "rec"), "--models", str(tmp_path / "models")],
                             capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and f"cannot listen on 127.0.0.1:{port}" in out.stderr, out.stderr
    assert "pick another --port" in out.stderr and "Traceback" not in out.stderr

    not_a_folder = tmp_path / "recordings-file"
    not_a_folder.write_text("this is a file, not a recordings folder")
    assert main(["serve", "--headless", "--port", str(free_port()), "--recordings", str(not_a_folder)]) == 2
    err = capsys.readouterr().err
    assert str(not_a_folder) in err and "--port" not in err and "Traceback" not in err
