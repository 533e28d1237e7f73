"""A loopback OpenAI-compatible server for the planner's tests: it answers each request with reply(body)."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

# reply(handler, request body) -> (status, body bytes); None: say nothing (the client times out)
Reply = Callable[[dict], tuple[int, bytes] | None]


class LoopbackLLM:
    """Records every request (path, headers, body) and answers it with reply(body); its url is the API base."""

    def __init__(self) -> None:
        self.reply: Reply = lambda body: (200, b"{}")
        self.requests: list[tuple[str, dict, dict]] = []  # path, headers, body
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802 - http.server's name
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                server.requests.append((self.path, dict(self.headers), body))
                answer = server.reply(body)
                if answer is None:
                    time.sleep(1.0)
                    return
                status, data = answer
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args) -> None:
                pass

        self.http = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.http.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.http.server_address[1]}/v1"
        threading.Thread(target=self.http.serve_forever, daemon=True).start()


def chat(text: str, finish: str = "stop") -> tuple[int, bytes]:
    return 200, json.dumps({"choices": [{"message": {"role": "assistant", "content": text},
                                         "finish_reason": finish}]}).encode()
