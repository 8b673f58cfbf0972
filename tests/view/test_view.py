"""tracegen view: the saved .rrd opens in Rerun; --serve renders in a real headless browser."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tracegen import cli
from tracegen.errors import InputError
from tracegen.view import load_items, save_view

rr = pytest.importorskip("rerun")

RERUN = Path(sys.executable).with_name("rerun")
CHROMIUM = next((p for p in map(shutil.which, ("chromium", "chromium-browser")) if p), None)
SCREENSHOT_DIR = os.environ.get("TRACEGEN_SCREENSHOT_DIR")
"""Set to keep the headless browser's screenshot of the served viewer (e.g. for a note)."""


def _rrd_entities(path: Path) -> str:
    out = subprocess.run([str(RERUN), "rrd", "print", str(path)], capture_output=True, text=True, check=True)
    return out.stdout + out.stderr


@pytest.mark.skipif(not RERUN.is_file(), reason="the rerun CLI of rerun-sdk is not installed")
def test_save_writes_an_rrd_that_rerun_verifies_with_every_layer(forged_root, tmp_path):
    path = save_view(load_items(forged_root), tmp_path / "forged.rrd")
    subprocess.run([str(RERUN), "rrd", "verify", str(path)], check=True, capture_output=True)
    text = _rrd_entities(path)
    layers = {
        "/world/cloud": "Points3D",
        "/world/camera": "Pinhole",
        "/world/camera/image": "Image",
        "/world/camera/tracks/main/moving": "LineStrips2D",
        "/world/trace/moving": "LineStrips3D",
        "/world/trace/end": "Points3D",
        "/world/frames/004": "Pinhole",
        "/instruction": "TextDocument",
    }
    for entity, archetype in layers.items():
        assert f" - {entity} - data columns: [{archetype}" in text, entity
    assert not list(tmp_path.glob(".*tmp*")), "the temporary file is renamed, not left behind"


def test_cli_save_and_one_line_errors_leave_no_file(forged_root, tmp_path, capsys):
    out = tmp_path / "v.rrd"
    assert cli.main(["view", str(forged_root), "-o", str(out), "--limit", "2"]) == 0
    assert out.is_file() and "2 sample(s)" in capsys.readouterr().out
    bad = tmp_path / "bad.rrd"
    assert cli.main(["view", str(tmp_path / "missing"), "--out", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "missing: no such file" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not bad.exists()


def test_save_refuses_a_name_rerun_would_not_open(forged_root, tmp_path):
    with pytest.raises(InputError, match=r"must end in \.rrd"):
        save_view(load_items(forged_root), tmp_path / "v.html")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def colourful_fraction(png: bytes) -> float:
    """Share of strongly coloured pixels in the 3D view (the default layout's left 55 %, below the top
    bar): Rerun's own UI is grey and white, the synthetic scene's point cloud is not."""
    import cv2

    rgb = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(np.int16)
    h, w = rgb.shape[:2]
    view = rgb[int(0.08 * h) : int(0.92 * h), : int(0.55 * w)]
    return float(((view.max(axis=-1) - view.min(axis=-1)) > 60).mean())


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium installed (apt-get install chromium)")
def test_served_viewer_renders_the_scene_in_headless_chromium(forged_root, tmp_path):
    playwright = pytest.importorskip("playwright.sync_api")
    web, grpc = _free_port(), _free_port()
    cmd = [sys.executable, "-m", "tracegen", "view", str(forged_root), "--serve"]
    cmd += ["--port", str(web), "--grpc-port", str(grpc)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = ""
        deadline = time.monotonic() + 60
        while "serving" not in line and time.monotonic() < deadline and proc.poll() is None:
            line = proc.stdout.readline()
        assert "serving" in line, f"tracegen view --serve did not start: {line!r}"
        url = line.split("open ", 1)[1].split()[0]
        args = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"]
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=args)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url)
            share, png = 0.0, b""
            deadline = time.monotonic() + 60
            while share < 0.02 and time.monotonic() < deadline:  # the wasm viewer takes a few seconds
                page.wait_for_timeout(1000)
                png = page.screenshot()
                share = colourful_fraction(png)
            browser.close()
        (tmp_path / "viewer.png").write_bytes(png)
        if SCREENSHOT_DIR:
            Path(SCREENSHOT_DIR).mkdir(parents=True, exist_ok=True)
            (Path(SCREENSHOT_DIR) / "viewer.png").write_bytes(png)
        shot = tmp_path / "viewer.png"
        assert share >= 0.02, f"the 3D view shows no scene ({share:.1%} coloured pixels): {shot}"
    finally:
        proc.kill()
        proc.wait()


@pytest.mark.skipif(not RERUN.is_file(), reason="the rerun CLI of rerun-sdk is not installed")
def test_2d_trace_is_drawn_on_the_image_only(tmp_path):
    from tracegen.trace import Trace, TraceMeta, query_grid
    from tracegen.view import ViewItem

    grid = query_grid(32, 24, 4)
    uv = grid[:, None] + np.linspace(0, 8, 5)[None, :, None]  # every point moves 8 px diagonally
    trace = Trace.from_pixels(uv, None, TraceMeta(image_size=(32, 24)))
    item = ViewItem("clip/000000", np.zeros((24, 32, 3), np.uint8), None, None, (trace,), ("wave",))
    text = _rrd_entities(save_view([item], tmp_path / "2d.rrd"))
    assert "/world/camera/tracks/main/moving" in text
    assert "/world/trace/moving" not in text  # no depth: nothing to lift
    assert "/world/cloud - data columns: [Points3D" not in text


def test_no_flag_without_a_display_asks_for_save_or_serve(forged_root, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert cli.main(["view", str(forged_root)]) == 1
    err = capsys.readouterr().err
    assert "use -o FILE.rrd or --serve" in err and "Traceback" not in err


def test_serve_on_a_taken_port_is_one_clear_error(forged_root):
    from tracegen.view import serve_view

    with socket.socket() as taken:
        taken.bind(("0.0.0.0", 0))
        port = taken.getsockname()[1]
        with pytest.raises(InputError, match=f"port {port} .*already in use"):
            serve_view(load_items(forged_root), grpc_port=port, web_port=_free_port())
