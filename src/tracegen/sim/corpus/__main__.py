"""``python -m tracegen.sim.corpus ...``: the corpus verb until it is mounted as ``tracegen sim corpus``."""

from __future__ import annotations

import argparse
import sys

from tracegen.errors import TracegenError
from tracegen.sim.corpus.cli import HELP, configure, run


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tracegen.sim.corpus", description=HELP)
    configure(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except TracegenError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
