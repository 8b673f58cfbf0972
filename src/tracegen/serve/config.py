"""Typed settings of ``tracegen serve``: where it listens, who may call it, batching and request limits."""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass, field

from tracegen.errors import ConfigError

LOOPBACK_NAMES = ("localhost",)


@dataclass(frozen=True)
class Limits:
    """What one request may ask for; a request beyond these gets a 4xx naming the field.

    max_body_bytes: request body size (413 beyond).  max_image_pixels / min_image_side: the RGB image
    (413 / 422).  max_instruction_chars, max_samples, max_steps, max_guidance: request fields (422).
    max_overrides: control ``--set`` overrides a ``plan`` request may carry.
    request_timeout_s: queueing + inference + planning of one request (504 beyond).
    max_queue: requests waiting for the model (503 beyond; the client retries with back-off).
    """

    max_body_bytes: int = 32 * 1024 * 1024
    max_image_pixels: int = 2048 * 2048
    min_image_side: int = 8
    max_instruction_chars: int = 1000
    max_samples: int = 16
    max_steps: int = 200
    max_guidance: float = 20.0
    max_overrides: int = 32
    request_timeout_s: float = 120.0
    max_queue: int = 256


@dataclass(frozen=True)
class BatchingConfig:
    """Dynamic batching: compatible requests (same image size, samples, steps, sampler, guidance,
    depth or not) that arrive within ``max_wait_s`` of the oldest waiting one run as one batch of at most
    ``max_batch`` observations. ``max_batch=1`` turns batching off."""

    max_batch: int = 8
    max_wait_s: float = 0.005


@dataclass(frozen=True)
class ServeConfig:
    """``tracegen serve`` settings.

    token: bearer token the clients must send (``Authorization: Bearer <token>``); required, with at
    least ``min_token_chars`` characters, whenever ``host`` is not a loopback address.
    device: ``cpu``, ``cuda``, ``cuda:N`` or ``auto`` (the model is loaded there once).
    torch_threads: 0 keeps torch's default.
    """

    host: str = "127.0.0.1"
    port: int = 8000
    token: str = ""
    device: str = "cpu"
    torch_threads: int = 0
    min_token_chars: int = 16
    batching: BatchingConfig = field(default_factory=BatchingConfig)
    limits: Limits = field(default_factory=Limits)

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"port: expected 0-65535, got {self.port}")
        if self.device not in ("cpu", "cuda", "auto") and not self.device.startswith("cuda:"):
            raise ConfigError(f"device: expected cpu, cuda, cuda:N or auto, got {self.device!r}")
        if self.batching.max_batch < 1:
            raise ConfigError(f"batching.max_batch: expected >= 1, got {self.batching.max_batch}")
        if self.batching.max_wait_s < 0:
            raise ConfigError(f"batching.max_wait_s: expected >= 0, got {self.batching.max_wait_s}")
        if self.token and len(self.token) < self.min_token_chars:
            raise ConfigError(f"token: use at least {self.min_token_chars} characters")
        if not self.token and not is_loopback(self.host):
            raise ConfigError(
                f"host {self.host}: not a loopback address, so a token is required "
                "(--token or TRACEGEN_TOKEN); refusing to start"
            )


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback IPs (127.0.0.0/8, ::1); ``0.0.0.0`` and names are not."""
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False
