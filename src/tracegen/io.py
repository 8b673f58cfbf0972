"""Small file helpers shared by every reader and writer.

Writers: atomic writes (a failed run leaves no partial file), with ordinary permissions (files 0644,
folders 0755, so other users and containers can read datasets and checkpoints). Readers: JSON and NPZ
files whose every failure (missing, unreadable, truncated, not UTF-8, not the format) is one
:class:`InputError` naming the file; NPZ files never load pickles.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tracegen.errors import InputError, TracegenError

FILE_MODE = 0o644
DIR_MODE = 0o755
READ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)
"""What decoding a damaged or foreign file raises (UnicodeDecodeError and JSONDecodeError are ValueErrors)."""


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    ``suffix`` defaults to ``path``'s own suffix, so libraries that choose a format by extension
    (numpy's ``.npz``, PIL's ``.png``) see the right one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=".tmp" + (path.suffix if suffix is None else suffix), dir=path.parent
    )
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, DIR_MODE if tmp.is_dir() else FILE_MODE)
        os.replace(tmp, path)
    finally:
        if tmp.is_dir() and not tmp.is_symlink():
            import shutil

            shutil.rmtree(tmp, ignore_errors=True)
        elif tmp.exists():
            tmp.unlink()


def make_temp_dir(target: str | Path) -> Path:
    """A fresh hidden folder beside ``target`` (mode 0755), to be filled and then renamed onto it."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    os.chmod(tmp, DIR_MODE)
    return tmp


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _reason(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    if isinstance(err, UnicodeDecodeError):
        return "not UTF-8 text"
    if isinstance(err, json.JSONDecodeError):
        return f"not valid JSON ({err.msg} at line {err.lineno})"
    if isinstance(err, OSError) and err.strerror:
        return err.strerror
    return f"{type(err).__name__}: {text[0]}" if text else type(err).__name__


def read_text(path: str | Path, what: str = "text") -> str:
    """A UTF-8 text file, or an :class:`InputError` naming ``path`` (missing, a folder, not UTF-8)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {what} file not found" + (" (a folder)" if path.is_dir() else ""))
    try:
        return path.read_text(encoding="utf-8")
    except READ_ERRORS as err:
        raise InputError(f"{path}: cannot read {what} ({_reason(err)})") from None


def read_json(path: str | Path, what: str = "JSON") -> Any:
    """A JSON file's value, or an :class:`InputError` naming ``path`` and the problem."""
    text = read_text(path, what)
    try:
        return json.loads(text)
    except ValueError as err:
        raise InputError(f"{path}: {what}: {_reason(err)}") from None


@contextlib.contextmanager
def open_npz(path: str | Path, what: str = "arrays") -> Iterator[Any]:
    """``np.load(path)`` of a .npz without pickles; any decoding error inside the block names ``path``."""
    import numpy as np

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {what} file not found")
    try:
        with np.load(path, allow_pickle=False) as data:
            if not hasattr(data, "files"):
                raise InputError(f"{path}: {what}: expected a .npz archive, got a single array")
            yield data
    except TracegenError:
        raise
    except READ_ERRORS as err:
        raise InputError(f"{path}: cannot read {what} ({_reason(err)})") from None


def to_jsonable(value: Any) -> Any:
    """Numpy arrays and scalars as lists and numbers, tuples as lists: ready for ``json.dumps``."""
    import numpy as np

    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value
