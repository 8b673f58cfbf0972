"""``tracegen view``: forged samples, RGB-D/sim episodes and predictions in a 3D viewer (Rerun).

Rerun (as LeRobot's dataset visualiser uses) gives a timeline to scrub through samples, pinhole
cameras drawn as frusta with their image, point clouds and coloured line strips, an ``.rrd`` file
format that its native and web viewers open later, and a web viewer served from the pip package
itself (offline). ``save_view`` writes an ``.rrd``; ``serve_view`` serves a live web viewer.

```python
from tracegen.view import ViewConfig, load_items, save_view

save_view(load_items("data/forged"), "forged.rrd")     # then: rerun forged.rrd
```
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tracegen.errors import BackendUnavailableError, InputError
from tracegen.view.config import ViewConfig
from tracegen.view.items import ViewItem, load_items

__all__ = ["ViewConfig", "ViewItem", "ViewServer", "load_items", "save_view", "serve_view", "spawn_view"]

RRD_SUFFIX = ".rrd"


def save_view(items: list[ViewItem], path: str | Path, config: ViewConfig | None = None) -> Path:
    """Write ``items`` as a Rerun recording (``.rrd``) at ``path``, atomically. Returns the path."""
    from tracegen.io import atomic_path
    from tracegen.view.record import blueprint, log_items, new_recording

    config = config or ViewConfig()
    path = Path(path)
    if path.suffix != RRD_SUFFIX:
        raise InputError(f"{path}: a saved view must end in {RRD_SUFFIX}")
    with atomic_path(path) as tmp:
        rec = new_recording(config)
        rec.save(tmp, default_blueprint=blueprint(items, config))
        log_items(rec, items, config)
        rec.flush()
        rec.disconnect()
    return path


def _check_port(port: int, what: str) -> None:
    """One clear error when ``port`` (Rerun binds all interfaces) is taken or invalid."""
    import socket

    if not 0 < port < 65536:
        raise InputError(f"port {port} ({what}): expected 1-65535")
    with socket.socket() as sock:
        try:
            sock.bind(("0.0.0.0", port))
        except OSError:
            raise InputError(f"port {port} ({what}): already in use; pick another") from None


@dataclass(frozen=True)
class ViewServer:
    """A live view: ``url`` opens the web viewer connected to ``grpc_url``. Servers stop with the process."""

    url: str
    grpc_url: str
    recording: object


def serve_view(
    items: list[ViewItem], config: ViewConfig | None = None, grpc_port: int = 9876, web_port: int = 9090
) -> ViewServer:
    """Serve ``items`` (gRPC on ``grpc_port``) and Rerun's web viewer (HTTP on ``web_port``), on localhost."""
    from urllib.parse import quote

    from tracegen.view.record import _rr, blueprint, log_items, new_recording

    config = config or ViewConfig()
    rr = _rr()
    for port, what in ((grpc_port, "data (gRPC)"), (web_port, "web viewer")):
        _check_port(port, what)
    rec = new_recording(config)
    try:
        grpc_url = rec.serve_grpc(grpc_port=grpc_port, default_blueprint=blueprint(items, config))
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=grpc_url)
        log_items(rec, items, config)
        rec.flush()
    except RuntimeError as err:
        raise BackendUnavailableError(f"cannot serve the view: {str(err).splitlines()[0]}") from None
    url = f"http://127.0.0.1:{web_port}/?url={quote(grpc_url, safe='')}"
    return ViewServer(url=url, grpc_url=grpc_url, recording=rec)


def spawn_view(items: list[ViewItem], config: ViewConfig | None = None) -> None:
    """Send ``items`` to Rerun's native viewer (started from the rerun-sdk package; needs a display)."""
    import os
    import shutil
    import sys

    from tracegen.view.record import _rr, blueprint, log_items, new_recording

    config = config or ViewConfig()
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or sys.platform != "linux"):
        raise BackendUnavailableError("no display for Rerun's native viewer; use -o FILE.rrd or --serve")
    beside = Path(sys.executable).with_name("rerun")
    executable = str(beside) if beside.is_file() else shutil.which("rerun")
    if executable is None:
        raise BackendUnavailableError("the rerun viewer is not installed: pip install 'tracegen[view]'")
    rec = new_recording(config)
    try:
        _rr().spawn(executable_path=executable, default_blueprint=blueprint(items, config), recording=rec)
        log_items(rec, items, config)
        rec.flush()
    except RuntimeError as err:
        raise BackendUnavailableError(
            f"Rerun's viewer did not start ({str(err).splitlines()[0]}); use -o FILE.rrd or --serve"
        ) from None
