"""The forged-dataset format (docs/data-format.md §3): constants and the card reader, used on both sides."""

import json
from pathlib import Path
from typing import Any

from tracegen.errors import InputError

FORMAT_NAME = "tracegen.forged"
SCHEMA_VERSION = 1
CARD_NAME = "dataset.json"
SHARD_DIR = "shards"
DEPTH_PNG_UNIT_M = 0.001
"""Depth PNGs in forged datasets are uint16 millimetres."""

COLUMNS = (
    "sample_id",
    "episode_id",
    "source",
    "embodiment",
    "query_frame",
    "image_png",
    "depth_png",
    "width",
    "height",
    "K",
    "num_points",
    "num_steps",
    "uvz",
    "valid",
    "visible",
    "has_depth",
    "instructions",
    "meta_json",
)
"""Columns of every shard, in order."""


def read_card(root: str | Path) -> dict[str, Any]:
    """The ``dataset.json`` card of the forged dataset at ``root``, checked for format and schema version."""
    path = Path(root) / CARD_NAME
    if not path.is_file():
        raise InputError(f"{root}: not a forged dataset (no {CARD_NAME})")
    try:
        text = path.read_text()
    except (OSError, ValueError) as err:
        raise InputError(f"{path}: cannot read dataset card ({err})") from None
    return parse_card(text, str(path))


def parse_card(text: str, path: str) -> dict[str, Any]:
    """A card's JSON ``text`` read from ``path`` (local or a URI), checked as :func:`read_card` does."""
    try:
        card = json.loads(text)
    except ValueError as err:
        raise InputError(f"{path}: cannot read dataset card ({err})") from None
    if not isinstance(card, dict) or card.get("format") != FORMAT_NAME:
        raise InputError(f"{path}: not a forged dataset card (format must be {FORMAT_NAME!r})")
    version = card.get("schema_version")
    if not isinstance(version, int) or version > SCHEMA_VERSION:
        raise InputError(
            f"{path}: schema_version {version!r} is not supported (this tracegen reads <= {SCHEMA_VERSION})"
        )
    return card
