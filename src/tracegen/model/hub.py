"""Checkpoints on the Hugging Face Hub: resolve a repo id (offline: from the local cache), push a folder.

``resolve_checkpoint("owner/name")`` returns the cached snapshot folder (``huggingface_hub``'s
``snapshot_download``; with ``HF_HUB_OFFLINE=1``, as on these machines, only the local cache is read), so
``TraceGen.from_pretrained`` and every ``--checkpoint`` take a folder or a Hub id. ``push_to_hub``
refreshes the model card and uploads ``config.json``, ``model.safetensors`` and ``README.md``.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from tracegen.errors import BackendUnavailableError, InputError

REPO_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")
"""``owner/name`` as the Hub spells model ids (an optional ``@revision`` follows)."""
CHECKPOINT_FILES = ("config.json", "model.safetensors", "README.md")
"""What a checkpoint on the Hub holds (training state stays local)."""


def is_repo_id(text: str) -> bool:
    """Whether ``text`` (without an ``@revision`` suffix) looks like a Hub model id."""
    return bool(REPO_ID.match(str(text).split("@", 1)[0]))


def resolve_checkpoint(name_or_path: str | Path, cache_dir: str | Path | None = None) -> Path:
    """A checkpoint folder: ``name_or_path`` itself when it exists, else the snapshot of a Hub id.

    ``owner/name@revision`` picks a revision (branch, tag or commit). Offline, only the local Hugging
    Face cache (``HF_HUB_CACHE``, or ``cache_dir``) is read; a miss is one clear error.
    """
    path = Path(name_or_path)
    if path.exists() or not is_repo_id(str(name_or_path)):
        return path
    from huggingface_hub import constants, snapshot_download
    from huggingface_hub.errors import HfHubHTTPError, LocalEntryNotFoundError

    repo_id, _, revision = str(name_or_path).partition("@")
    offline = bool(constants.HF_HUB_OFFLINE)
    try:
        folder = snapshot_download(
            repo_id,
            revision=revision or None,
            cache_dir=str(cache_dir) if cache_dir is not None else None,
            allow_patterns=list(CHECKPOINT_FILES),
            local_files_only=offline,
        )
    except LocalEntryNotFoundError:
        where = "the local Hugging Face cache" + (" (offline: HF_HUB_OFFLINE=1)" if offline else "")
        raise InputError(
            f"{name_or_path}: not a folder, and not in {where}; download it where the Hub is reachable "
            f"(hf download {repo_id}) or pass a checkpoint folder"
        ) from None
    except (HfHubHTTPError, OSError, ValueError) as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise InputError(f"{name_or_path}: not a folder, and not fetched from the Hub ({first})") from None
    return Path(folder)


def push_to_hub(
    directory: str | Path,
    repo_id: str,
    *,
    private: bool = False,
    token: str | None = None,
    commit_message: str = "Upload TraceGen checkpoint",
    card_info: Any = None,
    api: Any = None,
) -> Any:
    """Upload a checkpoint folder to the Hub model repo ``repo_id`` (created if missing); returns the commit.

    The model card is rewritten first (with ``card_info``, a :class:`tracegen.model.card.CardInfo`, and the
    folder's ``trainer_state.json``). ``api``: an ``huggingface_hub.HfApi`` or a stand-in with the same
    ``create_repo`` / ``upload_folder`` methods (tests use a local folder).
    """
    from tracegen import config as config_lib
    from tracegen.model.card import write_model_card
    from tracegen.model.config import TraceGenConfig

    directory = Path(directory)
    for name in CHECKPOINT_FILES[:2]:
        if not (directory / name).is_file():
            raise InputError(f"{directory}: no {name}; push a folder written by save_pretrained")
    if not is_repo_id(repo_id) or "@" in repo_id:
        raise InputError(f"{repo_id}: not a Hub model id (owner/name)")
    import json

    stored = json.loads((directory / CHECKPOINT_FILES[0]).read_text())
    config = config_lib.from_dict(
        TraceGenConfig, {k: v for k, v in stored.items() if not k.startswith("_")}, where=str(directory)
    )
    write_model_card(directory, config, card_info)
    if api is None:
        from huggingface_hub import HfApi, constants

        if constants.HF_HUB_OFFLINE:
            raise BackendUnavailableError(
                "push_to_hub: offline (HF_HUB_OFFLINE=1); unset it where the Hub is reachable"
            )
        api = HfApi(token=token)
    api.create_repo(repo_id, repo_type="model", private=private, exist_ok=True)
    return api.upload_folder(
        repo_id=repo_id,
        repo_type="model",
        folder_path=str(directory),
        allow_patterns=list(CHECKPOINT_FILES),
        commit_message=commit_message,
    )
