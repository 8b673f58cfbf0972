"""A tiny forged dataset (two synthetic RGB-D episodes, tiny forge config) for the export tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from tracegen.forge.config import tiny_config
from tracegen.forge.pipeline import run_forge
from tracegen.forge.sources import discover
from tracegen.forge.synthetic import make_scene, write_rgbd_episode


@pytest.fixture(scope="session")
def rgbd_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("export_rgbd")
    for name, seed in (("fixed", 0), ("handheld", 1)):
        scene = make_scene(num_frames=16, size=(96, 72), camera=name, seed=seed)
        write_rgbd_episode(scene, root / name, extra_meta={"camera": name})
    return root


@pytest.fixture(scope="session")
def forged_root(tmp_path_factory, rgbd_root) -> Path:
    out = tmp_path_factory.mktemp("export_forged") / "forged"
    summary = run_forge(discover(rgbd_root), out, tiny_config())
    assert summary.samples > 0
    return out
