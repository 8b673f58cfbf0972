"""The one command-line grammar every verb uses: ``-o/--out`` for an output, ``--config`` for a preset
(name or YAML file), ``--set KEY=VALUE`` for config overrides, and cheap deprecated aliases.

Each helper adds one argument with a fixed ``dest`` (``out``, ``config``, ``overrides``), so a verb's
``run`` reads ``args.out``, ``args.config`` and ``args.overrides`` whatever its subject. An old flag
given to :func:`add_out` / :func:`add_config` as ``aliases`` still works, hidden from ``--help``, and
prints one "deprecated" line naming the new flag.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any


class DeprecatedAlias(argparse.Action):
    """Stores like the flag it stands for (``self.new``) and says once on stderr to use that flag."""

    def __init__(self, option_strings: Sequence[str], dest: str, new: str = "", **kwargs: Any) -> None:
        self.new = new
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        print(f"{parser.prog}: {option_string} is deprecated; use {self.new}", file=sys.stderr)
        setattr(namespace, self.dest, True if self.nargs == 0 else values)


def _aliases(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    aliases: Sequence[str],
    dest: str,
    new: str,
    **kwargs: Any,
) -> None:
    for old in aliases:
        parser.add_argument(old, dest=dest, action=DeprecatedAlias, new=new, help=argparse.SUPPRESS, **kwargs)


def add_out(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    help: str,
    required: bool = True,
    default: str | None = None,
    metavar: str = "OUT",
    aliases: Sequence[str] = (),
) -> None:
    """``-o/--out OUT`` (``args.out``); ``aliases`` such as ``("--output",)`` stay accepted, deprecated
    (then ``run`` checks presence with :func:`require_out`)."""
    if required and aliases:
        help = f"{help} (required)"
    parser.add_argument(
        "-o",
        "--out",
        dest="out",
        required=required and not aliases,
        default=default,
        metavar=metavar,
        help=help,
    )
    _aliases(parser, aliases, "out", "-o/--out", metavar=metavar)


def add_config(
    parser: argparse.ArgumentParser,
    default: str,
    help: str,
    aliases: Sequence[str] = (),
) -> None:
    """``--config NAME|YAML`` (``args.config``), the preset a verb's resolver takes."""
    parser.add_argument("--config", dest="config", default=default, metavar="NAME|YAML", help=help)
    _aliases(parser, aliases, "config", "--config")


def add_set(parser: argparse.ArgumentParser, example: str, what: str = "config override") -> None:
    """``--set KEY=VALUE`` (repeatable, ``args.overrides``): dotted config fields, e.g. ``example``."""
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"{what}, e.g. {example} (repeatable)",
    )


def add_device(parser: argparse.ArgumentParser, what: str, default: str = "cpu") -> None:
    """``--device NAME`` (``args.device``): where ``what`` runs; checked by
    :func:`tracegen.devices.pick_device` in ``run`` (``--help`` needs no torch)."""
    parser.add_argument(
        "--device",
        default=default,
        metavar="NAME",
        help=f"torch device for {what}: cpu, cuda, cuda:1, ... or auto (the GPU if any; default {default})",
    )


def require_out(args: argparse.Namespace) -> str:
    """``args.out``; an :class:`InputError` if neither ``-o/--out`` nor an alias of it was given (with
    aliases argparse cannot enforce ``required`` itself)."""
    if not getattr(args, "out", None):
        from tracegen.errors import InputError

        raise InputError("-o/--out: required (where to write the output)")
    return args.out
