"""The ``tracegen`` command line. Thin: it parses arguments, then calls the library.

Each verb lives in ``tracegen.commands.<verb>``, a module with ``configure(parser)`` (add arguments)
and ``run(args) -> int``. Those modules import heavy libraries (torch, mujoco, ...) inside ``run``
so that ``tracegen --help`` stays fast. A verb whose module does not exist yet says so and exits 2.

Error policy (one place, here): an error tracegen raises on purpose, and an operating-system error that
names its file (missing, unwritable, full disk), is one line and exit status 1; anything else is one line
plus "rerun with --debug for the traceback" and exit status 3. ``--debug`` shows the traceback instead.
The CLI is offline unless ``--online`` is given: model hubs are read from the local cache only.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys
from collections.abc import Callable, Sequence

import tracegen
from tracegen.errors import TracegenError

VERBS: dict[str, str] = {
    "forge": "TraceForge: turn videos (human or robot, static or hand-held camera, with or without depth) "
    "into a dataset of observation-trace-language triplets",
    "train": "pretrain TraceGen on one or more forged datasets (CPU, GPU, or many GPUs via torchrun)",
    "warmup": "few-shot fine-tune a pretrained checkpoint on a handful (e.g. 5) of demonstrations",
    "predict": "one RGB(-D) image + instruction -> 3D trace (+ overlay picture, 3D view)",
    "execute": "trace -> end-effector path in the robot base frame -> joint commands via inverse kinematics",
    "sim": "the MuJoCo simulation suite: generate demonstrations, run a policy, measure success",
    "bench": "the benchmarks (trace accuracy, success rates, speed) as tables and plots",
    "serve": "a network inference server for robot controllers",
    "demo": "the whole loop end to end on an embedded default, offline, on a laptop CPU",
    "view": "a forged dataset, RGB-D/sim episode or prediction in a 3D viewer (Rerun; -o FILE.rrd, --serve)",
    "export": "a forged dataset in another format: export lerobot DATASET -o OUT (LeRobot v3.0)",
}

EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_INTERNAL = 3
EXIT_INTERRUPTED = 130
GLOBAL_FLAGS = ("--debug", "--online")
OFFLINE_ENV = ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE")
QUIET_ENV = "HF_HUB_DISABLE_PROGRESS_BARS"


def _command_module(verb: str):
    name = f"tracegen.commands.{verb}"
    if importlib.util.find_spec(name) is None:
        return None
    return importlib.import_module(name)


def _not_built(verb: str) -> Callable[[argparse.Namespace], int]:
    def run(_: argparse.Namespace) -> int:
        print(f"tracegen {verb}: not implemented yet in tracegen {tracegen.__version__}", file=sys.stderr)
        return EXIT_USAGE

    return run


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tracegen",
        description="TraceGen: learn manipulation from cross-embodiment videos through 3D traces.",
    )
    parser.add_argument("--version", action="version", version=f"tracegen {tracegen.__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error (any position)")
    parser.add_argument(
        "--online", action="store_true", help="allow model-hub downloads (default: offline, local cache only)"
    )
    sub = parser.add_subparsers(dest="verb", metavar="VERB", title="verbs")
    for verb, text in VERBS.items():
        module = _command_module(verb)
        verb_parser = sub.add_parser(
            verb,
            help=text if module is not None else f"{text} (not implemented yet)",
            description=text,
        )
        if module is None:
            verb_parser.set_defaults(_run=_not_built(verb), _accepts_any=True)
        else:
            module.configure(verb_parser)
            verb_parser.set_defaults(_run=module.run)
    return parser


def _split_global_flags(argv: Sequence[str]) -> tuple[list[str], set[str]]:
    """``--debug`` / ``--online`` may stand anywhere before a ``--``; return the rest and the flags seen."""
    rest, seen = [], set()
    for i, arg in enumerate(argv):
        if arg == "--":
            rest.extend(argv[i:])
            break
        if arg in GLOBAL_FLAGS:
            seen.add(arg)
        else:
            rest.append(arg)
    return rest, seen


def set_online(online: bool) -> None:
    """Offline by default: hub libraries read only their local cache unless ``online`` (and, with nothing
    to download, show no "Loading weights" progress bars that would break the one-line errors)."""
    for name in OFFLINE_ENV:
        if online:
            os.environ[name] = "0"
        else:
            os.environ.setdefault(name, "1")
    if not online and os.environ.setdefault(QUIET_ENV, "1") == "1" and "transformers" in sys.modules:
        sys.modules["transformers"].utils.logging.disable_progress_bar()


def error_line(err: BaseException) -> tuple[str, int]:
    """The one line an error prints and its exit status (see the module docstring)."""
    if isinstance(err, TracegenError):
        return f"error: {_first_line(err)}", EXIT_ERROR
    if isinstance(err, OSError) and err.filename is not None:
        reason = err.strerror or _first_line(err)
        return f"error: {err.filename}: {reason}", EXIT_ERROR
    text = _first_line(err)
    detail = f"{type(err).__name__}: {text}" if text else type(err).__name__
    return f"unexpected error: {detail} (rerun with --debug for the traceback)", EXIT_INTERNAL


def _first_line(err: BaseException) -> str:
    lines = str(err).strip().splitlines()
    return lines[0] if lines else ""


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``tracegen`` console script; returns the exit status."""
    argv, flags = _split_global_flags(sys.argv[1:] if argv is None else list(argv))
    set_online("--online" in flags)
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown and not getattr(args, "_accepts_any", False):
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    if args.verb is None:
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print(f"tracegen {args.verb}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as err:
        if "--debug" in flags:
            raise
        line, status = error_line(err)
        print(f"tracegen {args.verb}: {line}", file=sys.stderr)
        return status


if __name__ == "__main__":
    sys.exit(main())
