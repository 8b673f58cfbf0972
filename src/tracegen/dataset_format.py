"""Constants of the forged-dataset format (docs/data-format.md §3), shared by its writer and its readers."""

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
