"""Fixtures for the server tests: a small random TraceGen checkpoint saved locally, and a server on a free
loopback port that the tests start and stop themselves."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tracegen.model import TraceGen, load_config
from tracegen.serve.config import BatchingConfig, Limits, ServeConfig

TOKEN = "test-token-0123456789"


@pytest.fixture(autouse=True, scope="package")
def one_thread():
    """One torch thread per pytest worker (the CI runs two workers on two cores)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def small_serve_config(text_dir: Path):
    """The ``tiny`` structure shrunk for tests: 32 px, 10x10 grid, one decoder layer, a tiny BERT."""
    return load_config(
        "tiny",
        [
            "rgb_primary.image_size=32",
            "rgb_primary.conv_channels=[8,16,32]",
            "depth.image_size=32",
            "depth.conv_channels=[8,16,16]",
            f"text.source={text_dir}",
            "text.max_length=8",
            "fusion.width=64",
            "decoder.num_layers=1",
            "decoder.num_heads=2",
            "decoder.head_dim=32",
            "decoder.time_embed_dim=64",
            "decoder.steps_per_frame=4",
            "trace.grid_size=10",
            "flow.steps=3",
            "autocast_bf16=false",
        ],
    )


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory, tiny_bert_dir) -> Path:
    """A random small checkpoint (config.json + model.safetensors) with a tiny random BERT text encoder."""
    root = tmp_path_factory.mktemp("serve")
    torch.manual_seed(0)
    return TraceGen(small_serve_config(tiny_bert_dir)).save_pretrained(root / "ckpt")


@pytest.fixture(scope="session")
def model(checkpoint) -> TraceGen:
    """The checkpoint loaded once (read-only)."""
    return TraceGen.from_pretrained(checkpoint).eval()


def serve_config(**limits: object) -> ServeConfig:
    """Loopback, a free port, the test token, batching on (up to 4, 50 ms), small limits."""
    return ServeConfig(
        host="127.0.0.1",
        port=0,
        token=TOKEN,
        batching=BatchingConfig(max_batch=4, max_wait_s=0.05),
        limits=Limits(**{"max_body_bytes": 2_000_000, "max_image_pixels": 256 * 256, **limits}),
    )


@pytest.fixture(scope="module")
def server(model):
    """A running server for the module's tests (with the test token)."""
    from tracegen.serve.server import BackgroundServer

    with BackgroundServer(model, serve_config()) as running:
        yield running


@pytest.fixture()
def client(server):
    from tracegen.client import TraceGenClient

    return TraceGenClient(server.url, TOKEN, retries=1, backoff_s=0.05)


def observation(seed: int = 0, height: int = 40, width: int = 48):
    """A random RGB-D observation: rgb (H, W, 3) uint8, depth (H, W) metres, K (3, 3)."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 1.5, (height, width)).astype(np.float32)
    K = np.array([[50.0, 0, width / 2], [0, 50.0, height / 2], [0, 0, 1]])
    return rgb, depth, K


@pytest.fixture(scope="session")
def make_observation():
    """observation(seed, height, width) as a fixture (test modules cannot import this conftest)."""
    return observation


@pytest.fixture(scope="session")
def token() -> str:
    return TOKEN


@pytest.fixture(scope="session")
def make_serve_config():
    """serve_config(**limits) as a fixture."""
    return serve_config
