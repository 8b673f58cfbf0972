"""Training curves of a run folder: a real PNG from log.jsonl, and a clear error without one."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from tracegen.errors import InputError
from tracegen.viz.training import read_log, save_training_curves


def test_curves_png_from_a_run_log(tmp_path):
    rows = [{"kind": "train", "step": s, "loss": 1.0 / s} for s in range(1, 11)]
    rows += [
        {
            "kind": "val",
            "step": 5,
            "ade_px_moving": 9.0,
            "zero_motion_ade_px_moving": 10.0,
            "nearest_ade_px_moving": 7.0,
        },
        {
            "kind": "val",
            "step": 10,
            "ade_px_moving": 5.0,
            "zero_motion_ade_px_moving": 10.0,
            "nearest_ade_px_moving": 7.0,
        },
    ]
    (tmp_path / "log.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n{cut")
    train, val = read_log(tmp_path)
    assert len(train) == 10 and [v["step"] for v in val] == [5, 10]  # the cut last line is skipped
    out = save_training_curves(tmp_path, tmp_path / "curves.png")
    image = np.asarray(Image.open(out).convert("RGB"))
    assert image.shape[0] > 200 and image.std() > 10  # not blank


def test_curves_need_a_run_folder(tmp_path):
    with pytest.raises(InputError, match=r"no log\.jsonl"):
        save_training_curves(tmp_path, tmp_path / "x.png")
