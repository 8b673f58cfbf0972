"""tracegen.model.hub: from_pretrained takes a Hub id from the local cache (offline); push_to_hub uploads."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch

from tracegen.errors import InputError
from tracegen.model import TraceGen
from tracegen.model.hub import CHECKPOINT_FILES, is_repo_id, push_to_hub, resolve_checkpoint

COMMIT = "0123456789abcdef0123456789abcdef01234567"


@pytest.fixture()
def offline_cache(tmp_path, monkeypatch) -> Path:
    """An empty Hugging Face cache; the hub library is told to stay offline and to use it."""
    import huggingface_hub.constants as constants

    cache = tmp_path / "hf-cache"
    cache.mkdir()
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(cache))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    return cache


def _put_in_cache(cache: Path, repo_id: str, folder: Path, revision: str = "main") -> Path:
    """Lay out a snapshot as huggingface_hub's cache does: refs/<revision> -> snapshots/<commit>/files."""
    repo = cache / ("models--" + repo_id.replace("/", "--"))
    (repo / "refs").mkdir(parents=True, exist_ok=True)
    (repo / "refs" / revision).write_text(COMMIT)
    snapshot = repo / "snapshots" / COMMIT
    snapshot.mkdir(parents=True, exist_ok=True)
    for name in CHECKPOINT_FILES:
        shutil.copy(folder / name, snapshot / name)
    return snapshot


def test_repo_ids_are_told_apart_from_paths():
    assert is_repo_id("owner/name") and is_repo_id("owner/name.v2@main")
    assert not is_repo_id("runs/pre/best") and not is_repo_id("/abs/path") and not is_repo_id("name")


def test_from_pretrained_loads_a_hub_id_from_the_offline_cache(small_model, tmp_path, offline_cache):
    folder = small_model.save_pretrained(tmp_path / "ckpt")
    snapshot = _put_in_cache(offline_cache, "someone/tracegen-tiny", folder)
    assert resolve_checkpoint("someone/tracegen-tiny") == snapshot
    assert resolve_checkpoint("someone/tracegen-tiny@main") == snapshot
    loaded = TraceGen.from_pretrained("someone/tracegen-tiny")
    for (name, a), (_, b) in zip(
        sorted(small_model.checkpoint_state().items()), sorted(loaded.checkpoint_state().items()), strict=True
    ):
        assert torch.equal(a, b), name


def test_a_hub_id_missing_from_the_cache_is_one_clear_error(offline_cache):
    with pytest.raises(InputError, match="not in the local Hugging Face cache") as err:
        TraceGen.from_pretrained("someone/not-downloaded")
    assert "\n" not in str(err.value)


def test_an_existing_folder_wins_over_a_hub_id(tmp_path, monkeypatch):
    local = tmp_path / "owner" / "name"
    local.mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    assert resolve_checkpoint("owner/name") == Path("owner/name")


class LocalHub:
    """A stand-in for huggingface_hub.HfApi that stores repos in a local folder."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.created: list[tuple[str, bool]] = []

    def create_repo(self, repo_id, repo_type="model", private=False, exist_ok=False):
        assert repo_type == "model"
        (self.root / repo_id).mkdir(parents=True, exist_ok=exist_ok)
        self.created.append((repo_id, private))

    def upload_folder(self, repo_id, folder_path, repo_type="model", allow_patterns=None, commit_message=""):
        import fnmatch

        for path in Path(folder_path).iterdir():
            if allow_patterns is None or any(fnmatch.fnmatch(path.name, p) for p in allow_patterns):
                shutil.copy(path, self.root / repo_id / path.name)
        return f"commit:{commit_message}"


def test_push_to_hub_uploads_weights_config_and_card_but_not_training_state(small_model, tmp_path):
    folder = small_model.save_pretrained(tmp_path / "ckpt")
    (folder / "training_state.safetensors").write_bytes(b"optimizer moments stay local")
    (folder / "README.md").unlink()  # the card is written again before the upload
    hub = LocalHub(tmp_path / "hub")
    result = push_to_hub(folder, "me/tracegen-tiny", private=True, api=hub)
    assert result.startswith("commit:") and hub.created == [("me/tracegen-tiny", True)]
    uploaded = sorted(p.name for p in (hub.root / "me" / "tracegen-tiny").iterdir())
    assert uploaded == sorted(CHECKPOINT_FILES)
    # what was pushed loads back (here: from the stand-in's folder)
    TraceGen.from_pretrained(hub.root / "me" / "tracegen-tiny")


def test_push_refuses_folders_without_weights_and_bad_ids(tmp_path, small_model):
    with pytest.raises(InputError, match=r"no config\.json"):
        push_to_hub(tmp_path, "me/x", api=LocalHub(tmp_path))
    folder = small_model.save_pretrained(tmp_path / "ckpt")
    with pytest.raises(InputError, match="not a Hub model id"):
        push_to_hub(folder, "no-owner", api=LocalHub(tmp_path))


def test_push_offline_without_a_stand_in_says_so(small_model, tmp_path, offline_cache):
    from tracegen.errors import BackendUnavailableError

    folder = small_model.save_pretrained(tmp_path / "ckpt")
    with pytest.raises(BackendUnavailableError, match="offline"):
        push_to_hub(folder, "me/tracegen-tiny")
