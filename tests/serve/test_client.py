"""tracegen.client: connection errors and 503 are retried with exponential back-off, then reported in
one line; a bad URL is refused before any call."""

import urllib.error

import pytest

from tracegen.client import ServerError, TraceGenClient
from tracegen.errors import InputError


def flaky_urlopen(monkeypatch, failures):
    """urlopen that raises ``failures`` (in order) before calling the real one; returns the sleep log."""
    import urllib.request

    import tracegen.client as client_module

    real = urllib.request.urlopen
    pending = list(failures)
    sleeps = []

    def urlopen(*args, **kwargs):
        if pending:
            raise pending.pop(0)
        return real(*args, **kwargs)

    monkeypatch.setattr(urllib.request, "urlopen", urlopen)
    monkeypatch.setattr(client_module.time, "sleep", sleeps.append)
    return sleeps


def test_connection_errors_are_retried_with_backoff(server, token, monkeypatch):
    refused = urllib.error.URLError(ConnectionRefusedError(111, "refused"))
    sleeps = flaky_urlopen(monkeypatch, [refused, ConnectionResetError("reset")])
    client = TraceGenClient(server.url, token, retries=3, backoff_s=0.1)
    assert client.health()["status"] == "ok"
    assert sleeps == [0.1, 0.2]  # doubling back-off


def test_busy_server_503_is_retried(server, token, monkeypatch):
    busy = urllib.error.HTTPError(server.url, 503, "busy", {}, None)
    sleeps = flaky_urlopen(monkeypatch, [busy])
    assert TraceGenClient(server.url, token, retries=2, backoff_s=0.5).card()["trace"]["grid_size"] == 10
    assert sleeps == [0.5]


def test_an_unreachable_server_is_one_clear_error_after_the_retries(monkeypatch):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sleeps = flaky_urlopen(monkeypatch, [])
    with pytest.raises(ServerError, match="cannot reach the server") as info:
        TraceGenClient(f"http://127.0.0.1:{port}", retries=2, backoff_s=0.01).health()
    assert len(sleeps) == 2 and "\n" not in str(info.value)
    assert not TraceGenClient(f"http://127.0.0.1:{port}", retries=0).ready()


def test_a_bad_url_is_refused_up_front():
    with pytest.raises(InputError, match="url"):
        TraceGenClient("localhost:8000")
