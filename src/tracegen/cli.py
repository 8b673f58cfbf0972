"""The ``tracegen`` command line. Thin: it parses arguments, then calls the library.

Each verb lives in ``tracegen.commands.<verb>``, a module with ``configure(parser)`` (add arguments)
and ``run(args) -> int``. Those modules import heavy libraries (torch, mujoco, ...) inside ``run``
so that ``tracegen --help`` stays fast. A verb whose module does not exist yet says so and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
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
    "view": "a forged dataset, RGB-D/sim episode or prediction in a 3D viewer (Rerun; --save, --serve)",
    "export": "a forged dataset in another format: export lerobot DATASET OUT (LeRobot v3.0)",
}

EXIT_USAGE = 2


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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``tracegen`` console script; returns the exit status."""
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown and not getattr(args, "_accepts_any", False):
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    if args.verb is None:
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args._run(args) or 0)
    except TracegenError as err:
        print(f"tracegen {args.verb}: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"tracegen {args.verb}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
