"""Model presets, YAML copies and config validation."""

from __future__ import annotations

import pytest

from tracegen.errors import ConfigError
from tracegen.model import PRESETS, TraceGenConfig, load_config
from tracegen.model.config import MINILM_SOURCE
from tracegen.trace import TraceSpec


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_yaml_copies_equal_the_presets(name):
    assert load_config(f"model/{name}.yaml") == PRESETS[name]()  # shipped in tracegen/configs/


def test_presets_follow_the_issue():
    tiny, paper, large = (load_config(n) for n in ("tiny", "paper", "paper-large"))
    original = load_config("paper-original")
    assert isinstance(tiny.trace, TraceSpec) and tiny.trace.increment_scale == (0.05, 0.05, 0.04)
    # the learning fixes (issue 11): fitted on data, displacements, local condition; the authors' choices stay
    for cfg in (tiny, paper, large):
        assert cfg.flow.normalization == "data" and cfg.flow.target == "displacement"
        assert cfg.decoder.local_condition_dim > 0 and cfg.trace.increment_clip == 20.0
        assert cfg.flow.prediction == "sample" and cfg.flow.hold_end
    assert original.flow.normalization == "fixed" and original.flow.target == "increments"
    assert original.decoder.local_condition_dim == 0 and original.trace.increment_clip == 1.0
    assert original.flow.prediction == "velocity" and not original.flow.hold_end
    assert (tiny.decoder.steps_per_frame, tiny.decoder.patch_size, tiny.num_trace_tokens) == (0, 1, 400)
    # tiny regresses at the noise end; the paper presets keep the generative schedule
    assert tiny.flow.time_shift == 1000.0 and paper.flow.time_shift == large.flow.time_shift == 1.0
    # tiny has the end-point head; the paper presets keep the paper's fusion
    assert tiny.fusion.endpoints and not (paper.fusion.endpoints or large.fusion.endpoints)
    assert (
        tiny.text.source == MINILM_SOURCE
        and tiny.rgb_primary.backend == "conv"
        and tiny.depth.backend == "conv"
    )
    assert "dinov3" in paper.rgb_primary.source and "siglip-base-patch16-384" in paper.rgb_secondary.source
    assert paper.depth.depth_stem and paper.depth.source == paper.rgb_secondary.source
    assert "t5-base" in paper.text.source and paper.text.max_length == 128
    assert (paper.decoder.num_layers, paper.decoder.num_heads, paper.decoder.head_dim) == (6, 12, 64)
    assert (large.decoder.num_layers, large.decoder.num_heads) == (12, 16)
    assert (
        paper.decoder.steps_per_frame == 2
        and paper.decoder.patch_size == 2
        and paper.num_trace_tokens == 1600
    )
    assert all(c.frozen for c in paper.streams().values()) and paper.text.frozen


def test_overrides_and_errors():
    cfg = load_config("tiny", ["decoder.num_layers=2", "flow.solver=euler", "trace.horizon=16"])
    assert cfg.decoder.num_layers == 2 and cfg.flow.solver == "euler" and cfg.trace.horizon == 16
    with pytest.raises(ConfigError, match="steps_per_frame"):
        load_config("tiny", ["trace.horizon=12", "decoder.steps_per_frame=8"])
    assert load_config("tiny", ["trace.horizon=12"]).num_trace_tokens == 400  # 0 = the whole horizon
    with pytest.raises(ConfigError, match="patch_size"):
        load_config("tiny", ["decoder.patch_size=3"])
    with pytest.raises(ConfigError, match="cond_drop_prob"):
        load_config("tiny", ["flow.cond_drop_prob=1.0"])
    with pytest.raises(ConfigError, match="unknown"):
        load_config("tiny", ["decoder.nope=1"])
    with pytest.raises(ConfigError, match="not a preset"):
        load_config("huge")
    with pytest.raises(ConfigError, match="source"):
        load_config("tiny", ["rgb_primary.backend=hf"])
    assert isinstance(load_config("paper-large"), TraceGenConfig)
