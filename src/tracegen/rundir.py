"""Run-directory rules shared by every verb that writes a folder (forge, train, warmup, predict, ...).

- An output that is a file, or lies inside one of the run's inputs, is refused.
- An existing non-empty output needs ``--resume`` (continue it) or ``--overwrite`` (replace it).
- ``--resume`` checks that the recorded settings match the new ones and names what differs.
- Worker counts are capped at the machine's cores (with a warning).
"""

from __future__ import annotations

import os
import shutil
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from tracegen.errors import InputError

NEW, RESUME, OVERWRITE = "new", "resume", "overwrite"
SHOWN_DIFFERENCES = 4


def _inside(child: Path, parent: Path) -> bool:
    return child == parent or parent in child.parents


def refuse_inside_inputs(output: str | Path, inputs: Iterable[str | Path], flag: str = "--out") -> None:
    """Refuse an output folder that is one of ``inputs`` or lies inside one (the run would read its own
    output), or that holds one of them (``--overwrite`` would delete it)."""
    out = Path(output).resolve()
    for item in inputs:
        src = Path(item).resolve()
        if _inside(out, src):
            raise InputError(f"{flag} {output}: inside the input {item}; write the output outside its inputs")
        if src.exists() and _inside(src, out):
            raise InputError(f"{flag} {output}: holds the input {item}; write the output elsewhere")


def check_writable_parent(path: str | Path, flag: str = "--out") -> None:
    """The nearest existing ancestor of ``path`` must be a writable folder (not a file)."""
    parent = Path(path).absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{flag} {path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{flag} {path}: {parent} is not writable")


def is_nonempty_dir(path: str | Path) -> bool:
    path = Path(path)
    return path.is_dir() and any(path.iterdir())


def prepare_output(
    output: str | Path,
    resume: bool = False,
    overwrite: bool = False,
    inputs: Iterable[str | Path] = (),
    flag: str = "--out",
    clear: bool = True,
    can_resume: bool = True,
) -> str:
    """Apply the rules above to ``output``; returns ``"new"``, ``"resume"`` or ``"overwrite"``.

    With ``clear``, ``--overwrite`` removes the old folder's contents here, before the run starts, so the
    new run never mixes with the old one's files (writers that replace their files atomically pass False).
    """
    out = Path(output)
    if resume and overwrite:
        raise InputError("--resume and --overwrite: pass one of them")
    refuse_inside_inputs(out, inputs, flag)
    if out.exists() and not out.is_dir():
        raise InputError(f"{flag} {output}: exists and is not a folder")
    check_writable_parent(out, flag)
    if not is_nonempty_dir(out):
        return RESUME if resume else NEW
    if resume:
        return RESUME
    if not overwrite:
        how = "pass --overwrite"
        if can_resume:
            how = "pass --resume to continue it or --overwrite to replace it"
        raise InputError(f"{flag} {output}: already exists and is not empty; {how}")
    if not clear:
        return OVERWRITE
    if out.resolve() in (Path.cwd().resolve(), Path.home().resolve(), Path(out.anchor or "/").resolve()):
        raise InputError(f"{flag} {output}: refusing to overwrite the working, home or root folder")
    for child in out.iterdir():
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child)
        else:
            child.unlink()
    return OVERWRITE


def differences(
    saved: Mapping[str, Any], current: Mapping[str, Any], keys: Sequence[str] | None = None, prefix: str = ""
) -> list[str]:
    """``"key: old -> new"`` for each (dotted) key whose values differ; only ``keys`` if given."""
    out: list[str] = []
    names = sorted(set(saved) | set(current)) if keys is None else list(keys)
    for key in names:
        head, _, rest = key.partition(".")
        old, new = saved.get(head), current.get(head)
        if rest:
            if isinstance(old, Mapping) and isinstance(new, Mapping):
                out += differences(old, new, [rest], f"{prefix}{head}.")
            elif old != new:
                out.append(f"{prefix}{key}: {old!r} -> {new!r}")
        elif isinstance(old, Mapping) and isinstance(new, Mapping):
            out += differences(old, new, None, f"{prefix}{head}.")
        elif _plain(old) != _plain(new):
            out.append(f"{prefix}{key}: {old!r} -> {new!r}")
    return out


def _plain(value: Any) -> Any:
    return [_plain(v) for v in value] if isinstance(value, (list, tuple)) else value


def require_same(where: str, diffs: Sequence[str]) -> None:
    """Raise one InputError listing (some of) ``diffs`` if there are any."""
    if diffs:
        shown = "; ".join(diffs[:SHOWN_DIFFERENCES]) + (" ..." if len(diffs) > SHOWN_DIFFERENCES else "")
        raise InputError(
            f"--resume: {where} was started with other settings ({shown}); "
            "pass the same settings, or --overwrite to start again"
        )


def cap_workers(requested: int, tasks: int | None = None, flag: str = "--workers") -> int:
    """``requested`` (>= 1) capped at the machine's cores and at ``tasks``; warns when it caps."""
    if requested < 1:
        raise InputError(f"{flag}: expected >= 1, got {requested}")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    limit = min(cores, tasks) if tasks is not None else cores
    limit = max(1, limit)
    if requested > limit:
        why = f"{cores} core(s)" if limit == cores else f"{tasks} task(s)"
        print(f"warning: {flag} {requested} capped at {limit} ({why})", file=sys.stderr)
        return limit
    return requested
