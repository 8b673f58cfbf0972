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


def _options(parser) -> dict[str, str]:
    """Every option string of ``parser`` -> its dest (help-suppressed aliases included)."""
    return {o: a.dest for a in parser._actions for o in a.option_strings}


def _verb_parsers() -> dict[str, object]:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "verb")
    parsers = dict(sub.choices)
    sim_sub = next(a for a in parsers["sim"]._actions if a.dest == "sim_command")
    parsers.update({f"sim {k}": v for k, v in sim_sub.choices.items()})
    return parsers


OUTPUT_VERBS = ("forge", "train", "warmup", "execute", "bench", "demo", "export", "view", "sim corpus")
PRESET_VERBS = ("forge", "train", "execute", "bench", "demo", "sim corpus")
SET_VERBS = ("forge", "train", "warmup", "execute", "bench", "demo", "serve", "sim corpus")


def test_one_grammar_out_config_set():
    """-o/--out for an output, --config for a preset, --set for overrides, the same dests everywhere."""
    parsers = _verb_parsers()
    for verb in OUTPUT_VERBS:
        opts = _options(parsers[verb])
        assert opts.get("-o") == opts.get("--out") == "out", verb
    for verb in PRESET_VERBS:
        assert _options(parsers[verb]).get("--config") == "config", verb
    for verb in SET_VERBS:
        assert _options(parsers[verb]).get("--set") == "overrides", verb


@pytest.mark.parametrize(
    ("verb", "old", "new", "value"),
    [
        (["forge", "SRC"], "--output", "out", "o1"),
        (["bench", "paper"], "--budget", "config", "smoke"),
        (["demo"], "--preset", "config", "smoke"),
        (["view", "SRC"], "--save", "out", "x.rrd"),
        (["sim", "corpus", "-o", "c"], "--preset", "config", "tiny"),
    ],
)
def test_old_flags_are_deprecated_aliases(verb, old, new, value, capsys):
    args = cli.build_parser().parse_args([*verb, old, value])
    assert getattr(args, new) == value
    assert f"{old} is deprecated" in capsys.readouterr().err


def test_forge_without_out_is_a_one_line_error(tmp_path, capsys):
    assert cli.main(["forge", str(tmp_path)]) == 1
    assert "-o/--out: required" in capsys.readouterr().err
