"""tracegen.model.card: save_pretrained writes a Hub model card with the metadata a user needs."""

from __future__ import annotations

import json

from tracegen.model.card import CardInfo, closest_preset, read_card_metadata, write_model_card
from tracegen.model.config import load_config


def test_save_pretrained_writes_a_card_with_spec_normalisation_and_licence(small_model, tmp_path):
    path = small_model.save_pretrained(tmp_path / "ckpt")
    meta = read_card_metadata(path)  # parsed by huggingface_hub, as the Hub does
    assert meta["license"] == "apache-2.0" and meta["library_name"] == "tracegen"
    assert "robotics" in meta["tags"]
    tg = meta["tracegen"]
    assert tg["trace_spec"]["grid_size"] == small_model.config.trace.grid_size
    assert tg["normalization"]["scale"] == list(small_model.config.trace.increment_scale)
    assert tg["preset"].startswith("tiny")  # the small test config is tiny with a few changes
    assert tg["training_data"] is None and tg["metrics"] is None
    text = (path / "README.md").read_text()
    assert "from_pretrained" in text and "Not recorded" in text


def test_presets_are_recognised_exactly():
    assert closest_preset(load_config("tiny")) == ("tiny", 0)
    assert closest_preset(load_config("paper")) == ("paper", 0)


def test_training_checkpoint_card_has_data_summary_and_metrics(small_model, tmp_path):
    data = tmp_path / "forged"
    data.mkdir()
    counts = {"episodes": 3, "samples": 40, "samples_with_depth": 40}
    (data / "dataset.json").write_text(json.dumps({"counts": counts, "sources": [{"name": "sim"}]}))
    ckpt = small_model.save_pretrained(tmp_path / "ckpt")
    state = {
        "state": {"step": 120, "samples_seen": 960, "best_metric": 4.5, "best_step": 100},
        "train_config": {"model": "tiny", "data": {"paths": [str(data)]}, "val": {"best_metric": "ade_px"}},
        "val_metrics": {"ade_px": 4.5, "fde_px": 7.25, "broken": float("nan")},
    }
    (ckpt / "trainer_state.json").write_text(json.dumps(state))
    write_model_card(ckpt, small_model.config, CardInfo(license="cc-by-4.0", tags=("sim",)))
    tg = read_card_metadata(ckpt)["tracegen"]
    assert tg["preset"] == "tiny"
    assert tg["training_data"]["datasets"][0] == {
        "name": "forged",  # by name: a public card shows no local paths
        "samples": 40,
        "episodes": 3,
        "samples_with_depth": 40,
        "sources": ["sim"],
    }
    text = (ckpt / "README.md").read_text()
    assert str(tmp_path) not in text and small_model.config.text.source not in text  # local folders by name
    assert tg["training_data"]["steps"] == 120
    assert tg["metrics"] == {"val/ade_px": 4.5, "val/fde_px": 7.25, "best/ade_px": 4.5, "best/step": 100.0}
    meta = read_card_metadata(ckpt)
    assert meta["license"] == "cc-by-4.0" and "sim" in meta["tags"]
    assert "| val/ade_px | 4.5 |" in (ckpt / "README.md").read_text()
