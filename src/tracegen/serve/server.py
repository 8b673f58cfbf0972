"""Run the server: load the checkpoint once, check the token rule, serve with uvicorn.

:func:`serve` is what ``tracegen serve`` calls (blocks until Ctrl-C). :class:`BackgroundServer` runs the
same application in a thread on an already bound socket (port 0 = a free port), for tests, benchmarks
and notebooks::

    with BackgroundServer(model, ServeConfig(port=0)) as server:
        TraceGenClient(server.url).predict(rgb, "open the drawer")
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Sequence
from typing import Any

from tracegen.errors import BackendUnavailableError, InputError
from tracegen.serve.config import ServeConfig

log = logging.getLogger("tracegen.serve")
STARTUP_TIMEOUT_S = 30.0
POLL_S = 0.01


def _require_server_stack() -> None:
    try:
        import fastapi  # noqa: F401
        import msgpack  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError as err:
        raise BackendUnavailableError(
            f"tracegen serve needs the serve extra (pip install 'tracegen[serve]'): {err}"
        ) from None


def load_model(
    checkpoint: str, device: str = "cpu", torch_threads: int = 0, overrides: Sequence[str] = ()
) -> Any:
    """The checkpoint on ``device``, in eval mode (one clear error for a missing CUDA device).

    overrides: model config ``key=value`` settings applied after loading (``autocast_bf16=false``).
    """
    import torch

    from tracegen.devices import pick_device
    from tracegen.model import TraceGen

    device = str(pick_device(device))  # one clear error for a device this machine lacks
    if torch_threads > 0:
        torch.set_num_threads(torch_threads)
    return TraceGen.from_pretrained(checkpoint, overrides=list(overrides), device=device).eval()


def _bind(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as err:
        sock.close()
        raise InputError(f"--host {host} --port {port}: cannot listen there ({err.strerror})") from None
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def _uvicorn_server(app: Any, log_level: str) -> Any:
    import uvicorn

    config = uvicorn.Config(app, log_level=log_level, lifespan="on", access_log=False, timeout_keep_alive=30)
    return uvicorn.Server(config)


def serve(
    checkpoint: str, config: ServeConfig, log_level: str = "info", overrides: Sequence[str] = ()
) -> None:
    """Load ``checkpoint`` (with model config ``overrides``) and serve it at ``config.host:config.port``
    until interrupted."""
    _require_server_stack()
    from tracegen.serve.app import create_app

    sock = _bind(config.host, config.port)  # fail fast, before the model loads
    try:
        model = load_model(checkpoint, config.device, config.torch_threads, overrides)
    except BaseException:
        sock.close()
        raise
    app = create_app(model, config, checkpoint=checkpoint)
    host, port = sock.getsockname()[:2]
    auth = "bearer token required" if config.token else "no token: loopback only"
    log.info("%s on http://%s:%d/v1 (%s, %s)", checkpoint, host, port, config.device, auth)
    server = _uvicorn_server(app, log_level)
    server.run(sockets=[sock])
    if server.should_exit:
        # Only uvicorn's signal handler sets should_exit here (its startup failures exit on their own).
        # It re-raises the signal after its graceful shutdown, but CI once saw such a shutdown end with
        # exit 0 (the re-raised SIGINT lost): say "interrupted" here either way.
        raise KeyboardInterrupt


class BackgroundServer:
    """The application for ``model`` served from a thread (see the module docstring)."""

    def __init__(self, model: Any, config: ServeConfig | None = None, log_level: str = "warning") -> None:
        _require_server_stack()
        from tracegen.serve.app import create_app

        self.config = config or ServeConfig(port=0)
        self.app = create_app(model, self.config)
        self._server = _uvicorn_server(self.app, log_level)
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self.url = ""

    def __enter__(self) -> BackgroundServer:
        self._sock = _bind(self.config.host, self.config.port)
        host, port = self._sock.getsockname()[:2]
        self.url = f"http://{host}:{port}"
        self._thread = threading.Thread(
            target=self._server.run, kwargs={"sockets": [self._sock]}, name="tracegen-serve", daemon=True
        )
        self._thread.start()
        end = time.monotonic() + STARTUP_TIMEOUT_S
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > end:
                raise RuntimeError("tracegen serve: the background server did not start")
            time.sleep(POLL_S)
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(STARTUP_TIMEOUT_S)
        if self._sock is not None:
            self._sock.close()
