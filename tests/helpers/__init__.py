"""What test modules share besides fixtures (those are conftest.py's): waiting, ports, and per topic
browser, llm, policy_data and recordings."""

import socket
import time


def free_port() -> int:
    """A port nothing listens on now, for an app under test."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float = 30.0, what: str = "condition", interval: float = 0.05):
    """predicate()'s first truthy value, polled until timeout (then the test fails, naming what)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out waiting for {what}")
