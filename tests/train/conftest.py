"""Fixtures of the training tests: tiny synthetic forged datasets (grid 8 x 8, horizon 8, 32 px images)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))

from standin import SPEC

from tracegen.train.synthetic import SyntheticConfig, make_dataset

SMALL = SyntheticConfig(image_size=32, block_size=10, queries_per_episode=2)


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory) -> Path:
    """12 episodes x 2 samples of the block-push task."""
    return make_dataset(tmp_path_factory.mktemp("data") / "small", 12, SPEC, SMALL, seed=0)


@pytest.fixture(scope="session")
def other_dataset(tmp_path_factory) -> Path:
    """6 episodes of the warm-up look (variant 1)."""
    cfg = SyntheticConfig(image_size=32, block_size=10, queries_per_episode=2, variant=1)
    return make_dataset(tmp_path_factory.mktemp("data") / "other", 6, SPEC, cfg, seed=1, prefix="warm")


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread: the tiny ops here only lose time to thread hand-offs on a busy 2-core machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
