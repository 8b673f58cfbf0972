"""tracegen.serve.config and the CLI verb: the token rule (no token off loopback: refuse to start)."""

import pytest

from tracegen import cli
from tracegen.errors import ConfigError
from tracegen.serve.config import ServeConfig, is_loopback


@pytest.mark.parametrize(
    ("host", "loopback"),
    [
        ("127.0.0.1", True),
        ("127.0.0.2", True),
        ("::1", True),
        ("localhost", True),
        ("0.0.0.0", False),
        ("10.0.0.5", False),
        ("::", False),
        ("robot-box", False),
    ],
)
def test_loopback_addresses(host, loopback):
    assert is_loopback(host) is loopback


def test_a_non_loopback_host_without_a_token_refuses_to_start():
    with pytest.raises(ConfigError, match="token is required"):
        ServeConfig(host="0.0.0.0")
    with pytest.raises(ConfigError, match="at least 16"):
        ServeConfig(host="0.0.0.0", token="short")
    assert ServeConfig(host="0.0.0.0", token="x" * 16).token
    assert ServeConfig(host="127.0.0.1").token == ""


def test_cli_refuses_an_open_host_without_token_in_one_line(monkeypatch, capsys, tmp_path):
    monkeypatch.delenv("TRACEGEN_TOKEN", raising=False)
    assert cli.main(["serve", "--checkpoint", str(tmp_path), "--host", "0.0.0.0", "--port", "0"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "token is required" in err and "Traceback" not in err


def test_cli_reports_a_missing_checkpoint_in_one_line(monkeypatch, capsys, tmp_path):
    monkeypatch.delenv("TRACEGEN_TOKEN", raising=False)
    assert cli.main(["serve", "--checkpoint", str(tmp_path / "nope"), "--port", "0"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "checkpoint folder not found" in err


def test_cli_without_cuda_says_so_in_one_line(monkeypatch, capsys, checkpoint):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert cli.main(["serve", "--checkpoint", str(checkpoint), "--device", "cuda", "--port", "0"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no CUDA device" in err
