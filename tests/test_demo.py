"""tracegen demo (stage 0): camera-motion compensation and retargeting on a synthetic hand-held scene."""

import json

from tracegen.demo import SyntheticSceneConfig, run_demo
from tracegen.trace import Trace


def test_demo_writes_its_files_and_compensation_removes_camera_motion(tmp_path):
    summary = run_demo(tmp_path, SyntheticSceneConfig(width=96, height=72))
    assert summary["static_drift_px_without_compensation"] > 5.0  # the camera really moves
    assert summary["static_drift_px_with_compensation"] < 1e-6
    trace = Trace.load(tmp_path / "trace.npz")
    assert trace.num_steps == 33 and 1 < trace.num_valid < 33
    assert {p.name for p in tmp_path.iterdir()} == {"trace.npz", "overlay.png", "trace3d.png", "report.md"}
    json.dumps(summary)
