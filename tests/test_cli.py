"""tracegen.cli: the verbs of DESIGN.md §1, --version, and one-line errors without tracebacks."""

import subprocess
import sys

import pytest

import tracegen
from tracegen import cli


def test_help_lists_every_verb_of_the_design(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for verb in ("forge", "train", "warmup", "predict", "execute", "sim", "bench", "serve", "demo"):
        assert f"    {verb} " in out


def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--version"])
    assert capsys.readouterr().out.strip() == f"tracegen {tracegen.__version__}"


def test_verb_that_is_not_built_says_so_and_exits_nonzero(monkeypatch, capsys):
    monkeypatch.setattr(cli, "_command_module", lambda verb: None)
    assert cli.main(["serve", "--port", "1"]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.strip() == f"tracegen serve: not implemented yet in tracegen {tracegen.__version__}"


def test_no_verb_prints_help_and_exits_nonzero(capsys):
    assert cli.main([]) == cli.EXIT_USAGE
    assert "verbs" in capsys.readouterr().out


def test_library_errors_become_one_line_without_traceback(monkeypatch, capsys):
    from tracegen.errors import InputError

    class Broken:
        @staticmethod
        def configure(parser):
            parser.add_argument("--x")

        @staticmethod
        def run(args):
            raise InputError("image.png: not an image")

    monkeypatch.setattr(cli, "_command_module", lambda verb: Broken if verb == "predict" else None)
    assert cli.main(["predict"]) == 1
    assert capsys.readouterr().err == "tracegen predict: error: image.png: not an image\n"


def test_python_dash_m_tracegen_runs_the_cli():
    result = subprocess.run([sys.executable, "-m", "tracegen", "--version"], capture_output=True, text=True)
    assert result.returncode == 0 and result.stdout.strip() == f"tracegen {tracegen.__version__}"
