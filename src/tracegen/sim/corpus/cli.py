"""Deprecated location of the corpus command: it lives in :mod:`tracegen.commands.corpus` now.

Kept only until ``tracegen.commands.sim`` imports it from there; then this file goes.
"""

from tracegen.commands.corpus import HELP, configure, run

__all__ = ["HELP", "configure", "run"]
