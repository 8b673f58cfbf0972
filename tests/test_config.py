"""tracegen.config: presets, YAML files and key=value overrides for typed dataclass configs."""

from dataclasses import dataclass, field

import pytest

from tracegen import config as cfg
from tracegen.errors import ConfigError
from tracegen.trace import TraceSpec


@dataclass(frozen=True)
class Optim:
    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)


@dataclass(frozen=True)
class Run:
    name: str = "run"
    steps: int = 10
    bf16: bool = True
    solver: str | None = None
    optim: Optim = field(default_factory=Optim)
    trace: TraceSpec = field(default_factory=TraceSpec)


PRESETS = {"tiny": lambda: Run(name="tiny", steps=5), "big": lambda: Run(name="big", steps=1000)}


def test_preset_then_overrides_are_typed():
    run = cfg.resolve(Run, PRESETS, "tiny", ["steps=7", "optim.lr=0.5", "bf16=false", "trace.horizon=16"])
    assert (run.name, run.steps, run.optim.lr, run.bf16, run.trace.horizon) == ("tiny", 7, 0.5, False, 16)
    assert isinstance(run.steps, int) and isinstance(run.optim.lr, float)


def test_yaml_file_round_trips_through_to_dict(tmp_path):
    import yaml

    run = Run(name="x", optim=Optim(lr=0.1, betas=(0.8, 0.9)))
    path = tmp_path / "run.yaml"
    path.write_text(yaml.safe_dump(cfg.to_dict(run)))
    assert cfg.resolve(Run, PRESETS, str(path)) == run


def test_save_json_writes_a_loadable_file(tmp_path):
    run = Run(steps=3)
    cfg.save_json(run, tmp_path / "c.json")
    assert cfg.load_yaml(Run, tmp_path / "c.json") == run


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["stepz=3"], "unknown key 'stepz'"),
        (["steps=abc"], "Run.steps: expected an integer"),
        (["steps=2.5"], "expected an integer"),
        (["optim.betas=[1, 2, 3]"], "expected 2 values"),
        (["name.x=1"], "not a config section"),
        (["steps"], "expected key=value"),
        (["trace.grid_size=0"], "grid_size"),
    ],
)
def test_bad_overrides_fail_with_the_key_named(overrides, message):
    with pytest.raises(ConfigError, match=message):
        cfg.resolve(Run, PRESETS, "tiny", overrides)


def test_unknown_preset_lists_the_known_ones():
    with pytest.raises(ConfigError, match="big, tiny"):
        cfg.resolve(Run, PRESETS, "huge")


def test_shipped_yaml_configs_are_package_data(tmp_path, monkeypatch):
    """``model/tiny.yaml`` resolves to tracegen/configs/ from any working directory; a real file wins."""
    import yaml

    from tracegen.model import PRESETS as MODEL_PRESETS
    from tracegen.model import TraceGenConfig

    monkeypatch.chdir(tmp_path)
    shipped = cfg.packaged_config("model/tiny.yaml")
    assert shipped is not None and shipped.is_file() and "tracegen" in shipped.parts
    assert cfg.packaged_config("model/none.yaml") is None and cfg.packaged_config("../pyproject.toml") is None
    assert cfg.resolve(TraceGenConfig, {}, "model/tiny.yaml") == MODEL_PRESETS["tiny"]()
    (tmp_path / "model").mkdir()
    run = Run(steps=7)
    (tmp_path / "model" / "tiny.yaml").write_text(yaml.safe_dump(cfg.to_dict(run)))
    assert cfg.resolve(Run, PRESETS, "model/tiny.yaml") == run


@pytest.mark.parametrize(
    ("module", "preset", "override", "field_path", "value"),
    [
        ("tracegen.model.config", "tiny", "decoder.num_layers=3", ("decoder", "num_layers"), 3),
        ("tracegen.train.config", "tiny", "steps=17", ("steps",), 17),
        ("tracegen.sim.config", "default", "render.width=48", ("render", "width"), 48),
        ("tracegen.control.config", "default", "ik.max_iters=7", ("ik", "max_iters"), 7),
        ("tracegen.sim.corpus.config", "tiny", "seed=5", ("seed",), 5),
        ("tracegen.demo", "smoke", "eval_episodes=2", ("eval_episodes",), 2),
        ("tracegen.forge.config", "tiny", "tracking.query_stride=3", ("tracking", "query_stride"), 3),
        ("tracegen.bench.config", "smoke", "rollouts=3", ("rollouts",), 3),
    ],
)
def test_every_part_resolves_its_presets_through_one_name(module, preset, override, field_path, value):
    """``<part>.resolve_config(preset, ["key=value"])`` is the resolver of every part's config, and an
    unknown preset is one ConfigError naming it."""
    import importlib

    resolve_config = importlib.import_module(module).resolve_config
    got = resolve_config(preset, [override])
    for name in field_path:
        got = getattr(got, name)
    assert got == value
    with pytest.raises(ConfigError, match="no-such-preset"):
        resolve_config("no-such-preset")
