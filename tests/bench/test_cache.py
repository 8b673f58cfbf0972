"""tracegen.bench.cache: stages are keyed by their config, reused when done, resumed when unfinished."""

from __future__ import annotations

from tracegen.bench.cache import STAGE_FILE, StageCache, code_digest, digest


def test_digest_is_stable_and_ignores_key_order_and_tuple_vs_list():
    assert digest({"a": 1, "b": (1, 2)}) == digest({"b": [1, 2], "a": 1})
    assert digest({"a": 1}) != digest({"a": 2})


def test_a_done_stage_is_reused_and_a_changed_key_builds_a_new_one(tmp_path):
    calls = []

    def build(folder):
        calls.append(folder)
        (folder / "out.txt").write_text("x")
        return {"n": len(calls)}

    first = StageCache(tmp_path, log=lambda _: None).run("data", {"episodes": 3}, build)
    again = StageCache(tmp_path, log=lambda _: None).run("data", {"episodes": 3}, build)
    other = StageCache(tmp_path, log=lambda _: None).run("data", {"episodes": 4}, build)
    assert not first.reused and again.reused and not other.reused
    assert again.record["n"] == 1 and other.record["n"] == 2 and len(calls) == 2
    assert again.path == first.path != other.path
    assert "stage_seconds" in first.record


def test_an_unfinished_stage_is_built_again_in_the_same_folder(tmp_path):
    seen = []

    def crash(folder):
        (folder / "partial.txt").write_text("half")
        raise RuntimeError("interrupted")

    cache = StageCache(tmp_path, log=lambda _: None)
    try:
        cache.run("train", {"steps": 2}, crash)
    except RuntimeError:
        pass
    folder = next((tmp_path / "stages").iterdir())
    assert not (folder / STAGE_FILE).exists()

    def resume(folder):
        seen.append((folder / "partial.txt").read_text())  # the builder can continue what is there
        return {}

    out = StageCache(tmp_path, log=lambda _: None).run("train", {"steps": 2}, resume)
    assert seen == ["half"] and out.path == folder and (folder / STAGE_FILE).is_file()


def test_one_run_looks_each_stage_up_once(tmp_path):
    lines = []
    cache = StageCache(tmp_path, log=lines.append)
    for _ in range(3):
        cache.run("corpus", {"n": 1}, lambda folder: {})
    assert len(cache.outputs) == 1 and len(lines) == 1
    assert cache.summary()[0]["stage"] == "corpus"


def test_a_later_training_field_at_its_default_keeps_the_stage_key():
    """optim.lr_scales (added after stages were first cached) is left out of a training stage's key while
    it holds its default, so a cache made before it existed is still found; set, it changes the key."""
    from tracegen.bench.stages import train_key
    from tracegen.config import to_dict
    from tracegen.train.config import resolve_config

    plain = resolve_config("tiny")
    before = to_dict(plain)
    before["optim"].pop("lr_scales")  # the key as written before the field existed
    assert digest(train_key(plain)) == digest(before)
    scaled = resolve_config("tiny", ['optim.lr_scales=[["goal_net.*", 10]]'])
    assert digest(train_key(scaled)) != digest(before)
    assert "lr_scales" in train_key(scaled)["optim"]


def _package(root, model="w = 1\n", sim="x = 1\n"):
    (root / "model").mkdir(parents=True, exist_ok=True)
    (root / "sim").mkdir(exist_ok=True)
    (root / "model" / "net.py").write_text(model)
    (root / "sim" / "env.py").write_text(sim)
    (root / "trace.py").write_text("T = 32\n")
    return str(root)


def test_the_code_digest_follows_the_named_parts_of_the_source_only(tmp_path):
    before = code_digest(("model", "trace.py"), _package(tmp_path / "a"))
    assert code_digest(("model", "trace.py"), _package(tmp_path / "b")) == before  # same source
    assert code_digest(("model", "trace.py"), _package(tmp_path / "c", sim="x = 2\n")) == before  # not named
    assert code_digest(("model", "trace.py"), _package(tmp_path / "d", model="w = 2\n")) != before
    assert code_digest(("model",), _package(tmp_path / "a")) != before  # trace.py no longer in it


def test_a_stage_built_by_other_code_is_built_again_on_resume(tmp_path, monkeypatch):
    import tracegen.bench.cache as cache_module

    calls = []

    def build(folder):
        calls.append(folder)
        return {}

    first = StageCache(tmp_path, log=lambda _: None).run("warmup", {"steps": 3}, build, code=("model",))
    again = StageCache(tmp_path, log=lambda _: None).run("warmup", {"steps": 3}, build, code=("model",))
    monkeypatch.setattr(cache_module, "code_digest", lambda parts, root="": "changedcode0")
    changed = StageCache(tmp_path, log=lambda _: None).run("warmup", {"steps": 3}, build, code=("model",))
    assert again.reused and not changed.reused and changed.path != first.path and len(calls) == 2


def test_the_stages_name_source_that_exists():
    from tracegen.bench import stages

    for parts in (stages.SIM_CODE, stages.FORGE_CODE, stages.TRAIN_CODE, stages.ROLLOUT_CODE):
        assert len(code_digest(parts)) == 12
