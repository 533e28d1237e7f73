"""The command line against hostile input (issue 23): text it did not write (a planner's reply, a file's name, a
message quoting a file) reaches the terminal inert, and the access token need not sit on the command line."""

from __future__ import annotations

import http.server
import json
import re
import threading
from collections.abc import Iterator

import pytest

from hulc2_app.cli import main
from hulc2_app.errors import Hulc2Error

ESCAPES = "\x1b[2J\x1b]52;c;aGVsbG8=\x07\x9b31m"  # clear the screen, write the clipboard (OSC 52), a C1 CSI
OBEYED = ("\x1b", "\x07", "\x9b")


def _inert(text: str) -> bool:
    return not any(c in text for c in OBEYED)


@pytest.fixture
def planner_server(monkeypatch) -> Iterator[None]:
    """An OpenAI-compatible server on loopback whose every completion carries terminal escapes."""

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_POST(self) -> None:  # noqa: N802 - the http.server hook's name
            self.rfile.read(int(self.headers["Content-Length"]))
            content = f"open_drawer()\n# {ESCAPES} a comment the plan keeps in its completion\n"
            body = json.dumps({"choices": [{"message": {"content": content}, "finish_reason": "stop"}]}).encode()
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args) -> None:  # quiet in the test's output
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    monkeypatch.setenv("HULC2_LLM_BASE_URL", f"http://127.0.0.1:{server.server_address[1]}/v1")
    yield
    server.shutdown()
    server.server_close()


def test_a_planners_escapes_are_shown_not_obeyed(planner_server, capsys):
    assert main(["plan", "open the drawer", "--backend", "openai"]) == 0
    out = capsys.readouterr()
    assert "completion:" in out.out and _inert(out.out) and _inert(out.err), (out.out, out.err)
    assert "# \\x1b[2J\\x1b]52;c;aGVsbG8=\\x07\\x9b31m a comment" in out.out  # shown as text: what the model sent
    assert main(["plan", "open the drawer", "--backend", "openai", "--json"]) == 0  # the reply kept exactly, JSON-escaped
    text = capsys.readouterr().out
    assert _inert(text) and ESCAPES in json.loads(text)["completion"]


def test_a_file_name_with_escapes_is_shown_not_obeyed(tmp_path, capsys):
    bad = tmp_path / f"play{ESCAPES}.mcap"
    bad.write_bytes(b"not a recording" + ESCAPES.encode())  # a message quoting the file's name or its bytes
    main(["info", str(bad)])  # a damaged recording: its summary names the file
    out = capsys.readouterr()
    assert "\\x1b[2J" in out.out and _inert(out.out) and _inert(out.err), out.out
    assert main(["info", str(tmp_path / f"gone{ESCAPES}.mcap")]) == 2  # a usage error quoting the path
    err = capsys.readouterr().err
    assert err.startswith("hulc2-app info: ") and _inert(err) and "\\x1b[2J" in err


@pytest.mark.parametrize("error", [
    Hulc2Error(f"some.mcap: the metadata reads {ESCAPES}"),  # the app's messages often quote a file's contents
    PermissionError(13, "Permission denied", f"some{ESCAPES}.mcap"),
])
def test_an_error_quoting_a_file_is_shown_not_obeyed(error, monkeypatch, capsys, tmp_path):
    from hulc2_app.record import summary

    def hostile(path, verify=False):
        raise error

    monkeypatch.setattr(summary, "inspect", hostile)
    (tmp_path / "some.mcap").write_bytes(b"")
    assert main(["info", str(tmp_path / "some.mcap")]) in (1, 2)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and _inert(err) and "\\x07" in err, err


def test_info_and_recover_say_what_a_path_really_is(tmp_path, capsys):
    (tmp_path / "loop.mcap").symlink_to("loop.mcap")
    (tmp_path / "broken.mcap").symlink_to("nowhere.mcap")
    for command in ("info", "recover"):
        for name, says in (("loop.mcap", "symlink loop"), ("broken.mcap", "broken symlink"), ("gone.mcap", "not found")):
            assert main([command, str(tmp_path / name)]) == 2
            err = capsys.readouterr().err
            assert says in err and "does not exist" not in err.split(":", 2)[-1].split("(")[0], err


def test_json_output_escapes_control_characters():
    text = json.dumps({"plan": ESCAPES + "\u202e"}, indent=2, default=float)  # as main prints --json
    assert _inert(text) and "\\u001b" in text and "\\u202e" in text


TOKEN = "env-token-0123456789abcdef"
FLAG_TOKEN = "flag-token-0123456789abcdef"


def test_the_token_comes_from_the_environment_or_a_file_not_only_the_command_line(tmp_path, monkeypatch):
    from hulc2_app.cli import _parser
    from hulc2_app.cli.serve import TOKEN_ENV, serve_config

    parse_args = _parser()[0].parse_args

    monkeypatch.setenv(TOKEN_ENV, TOKEN)
    assert serve_config(parse_args(["serve"])).token == TOKEN
    assert serve_config(parse_args(["serve", "--token", FLAG_TOKEN])).token == FLAG_TOKEN  # a flag says it outright
    token_file = tmp_path / "token"
    token_file.write_text(f"  {FLAG_TOKEN}  \nthe first line only\n")
    assert serve_config(parse_args(["serve", "--token-file", str(token_file)])).token == FLAG_TOKEN
    monkeypatch.delenv(TOKEN_ENV)
    assert serve_config(parse_args(["serve"])).token is None  # a new one for this launch


def test_a_token_file_or_variable_that_gives_no_usable_token_is_one_line(tmp_path, monkeypatch, capsys):
    from hulc2_app.cli.serve import TOKEN_ENV

    empty, bad, unreadable = tmp_path / "empty", tmp_path / "bad", tmp_path / "unreadable"
    empty.write_text("\n")
    bad.write_text("short\n")
    unreadable.write_bytes(b"\xff\xfe not text")
    for path, message in ((tmp_path / "missing", "cannot read --token-file"), (tmp_path, "cannot read --token-file"),
                          (empty, "is empty"), (bad, "the token must be at least 16"),
                          (unreadable, "cannot read --token-file")):
        assert main(["serve", "--headless", "--token-file", str(path)]) == 2, path
        err = capsys.readouterr().err
        assert message in err and str(path) in err and err.count("\n") == 1, err
    monkeypatch.setenv(TOKEN_ENV, "short")
    assert main(["serve", "--headless"]) == 2
    err = capsys.readouterr().err
    assert f"{TOKEN_ENV}: the token must be at least 16" in err and err.count("\n") == 1, err


def test_serve_help_says_the_token_flag_shows_in_ps(capsys):
    with pytest.raises(SystemExit):
        main(["serve", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "HULC2_TOKEN" in help_text and "--token-file" in help_text and re.search(r"\bps\b", help_text), help_text
