"""Cached, resumable benchmark stages keyed by their config.

A stage is a folder ``ROOT/stages/<name>-<digest>`` where ``digest`` hashes the stage's key: every
setting its output depends on, including the digests of the stages it reads. A stage is *done* when its
``stage.json`` (key + the record the stage returned) exists; it is written last, atomically. A rerun
reuses done stages (each is looked up once per run) and calls the builder again on an unfinished
folder, whose own writers resume (simulated episodes and forged shards are skipped when complete,
training continues from its last checkpoint). Changing one setting changes the digests of that stage
and of those downstream only. A stage also names the parts of tracegen's source its output depends on
(``code``: sub-packages such as ``"model"`` or modules such as ``"trace.py"``); their content is hashed into
the key, so a ``--resume`` after the code changed rebuilds those stages instead of reusing stale output.
"""

from __future__ import annotations

import functools
import hashlib
import json
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tracegen.errors import InputError
from tracegen.io import atomic_write_text

STAGE_FILE = "stage.json"
DIGEST_CHARS = 12


def digest(key: Mapping[str, Any]) -> str:
    """A short stable hash of a JSON-able key (sorted keys, tuples as lists)."""
    text = json.dumps(key, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:DIGEST_CHARS]


@functools.cache
def code_digest(parts: tuple[str, ...], root: str = "") -> str:
    """A short hash of the Python source of ``parts`` of the package at ``root`` (default: tracegen's own
    folder): each part a sub-package (every ``.py`` under it) or a module file, by relative path."""
    base = Path(root) if root else Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for part in sorted(parts):
        path = base / part
        if path.is_dir():
            files = sorted(path.rglob("*.py"))
        elif path.is_file():
            files = [path]
        else:
            raise ValueError(f"code_digest: {path} is neither a sub-package nor a module")
        for f in files:
            h.update(f.relative_to(base).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:DIGEST_CHARS]


@dataclass(frozen=True)
class StageOutput:
    """A finished stage: its folder, digest, the builder's record, and whether it was reused."""

    name: str
    path: Path
    digest: str
    record: dict[str, Any]
    reused: bool


@dataclass
class StageCache:
    """Runs stages under ``root/stages``; ``log`` receives one line per stage (reused / built)."""

    root: Path
    log: Callable[[str], None] = print
    outputs: list[StageOutput] = field(default_factory=list)

    def run(
        self,
        name: str,
        key: Mapping[str, Any],
        build: Callable[[Path], dict[str, Any]],
        code: tuple[str, ...] = (),
    ) -> StageOutput:
        """The stage ``name`` for ``key``: reused when done, else ``build(folder)`` (which may resume).
        ``code``: the parts of tracegen whose source the output depends on (see :func:`code_digest`)."""
        key = json.loads(json.dumps(dict(key), default=str))
        if code:
            key["code"] = code_digest(tuple(code))
        d = digest({"stage": name, **key})
        for seen in self.outputs:
            if seen.digest == d and seen.name == name:
                return seen
        folder = Path(self.root) / "stages" / f"{name}-{d}"
        marker = folder / STAGE_FILE
        if marker.is_file():
            try:
                saved = json.loads(marker.read_text())
            except (OSError, ValueError) as err:
                raise InputError(f"{marker}: unreadable stage record ({err}); delete the folder") from None
            out = StageOutput(name, folder, d, saved.get("record", {}), True)
            self.log(f"[bench] {name} ({d}): reused")
        else:
            folder.mkdir(parents=True, exist_ok=True)
            self.log(f"[bench] {name} ({d}): running")
            start = time.perf_counter()
            record = build(folder)
            record = {**record, "stage_seconds": round(time.perf_counter() - start, 1)}
            atomic_write_text(marker, json.dumps({"stage": name, "key": key, "record": record}, indent=1))
            out = StageOutput(name, folder, d, record, False)
        self.outputs.append(out)
        return out

    def summary(self) -> list[dict[str, Any]]:
        """One row per stage used in this run: name, digest, reused, seconds it took when it was built."""
        return [
            {
                "stage": o.name,
                "digest": o.digest,
                "reused": o.reused,
                "seconds": o.record.get("stage_seconds"),
            }
            for o in self.outputs
        ]


__all__ = ["StageCache", "StageOutput", "code_digest", "digest"]
