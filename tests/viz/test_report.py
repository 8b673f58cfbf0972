"""tracegen.viz.report / tracegen forge --report: one self-contained HTML page per forged dataset."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tracegen import cli
from tracegen.forge.config import tiny_config
from tracegen.forge.pipeline import run_forge
from tracegen.forge.sources import discover
from tracegen.forge.synthetic import make_scene, write_rgbd_episode
from tracegen.viz.report import ReportConfig, build_report


@pytest.fixture(scope="module")
def rgbd_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("report_rgbd")
    for name, seed in (("fixed", 0), ("handheld", 1)):
        write_rgbd_episode(make_scene(num_frames=16, size=(96, 72), camera=name, seed=seed), root / name)
    return root


@pytest.fixture(scope="module")
def forged(rgbd_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "forged"
    return out, run_forge(discover(rgbd_root), out, tiny_config())


def test_report_shows_counts_rejections_instructions_and_overlays(forged):
    root, summary = forged
    page = build_report(root, summary, ReportConfig(overlays=3, per_episode=2))
    assert f'<td class="num">{summary.samples}</td>' in page
    for reason in summary.rejected:
        assert reason in page
    assert "Slide the card to the right." in page  # the synthetic scenes' instruction
    assert "source" in page and "Backend: <code>offline</code>" in page
    assert len(re.findall(r'<img src="data:image/png;base64,', page)) == 3


def test_report_is_self_contained(forged):
    page = build_report(forged[0])
    assert not re.search(r'(src|href)="(https?:)?//', page), "nothing is fetched from elsewhere"
    assert "<script" not in page


def test_overlays_take_at_most_per_episode_samples_from_each_episode(forged):
    page = build_report(forged[0], config=ReportConfig(overlays=10, per_episode=1))
    captions = re.findall(r'alt="([^"]+)"', page)
    episodes = [c.split("/")[0] for c in captions]
    assert len(captions) == 2 and len(set(episodes)) == 2


def test_forge_report_flag_writes_report_html(rgbd_root, tmp_path, capsys):
    out = tmp_path / "forged"
    code = cli.main(["forge", str(rgbd_root), "-o", str(out), "--config", "tiny", "--report", "--quiet"])
    assert code == 0
    assert (out / "report.html").is_file() and "report:" in capsys.readouterr().out
