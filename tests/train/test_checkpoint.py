"""tracegen.train.checkpoint: damaged training checkpoints fail with one line, never a traceback."""

import json

import pytest

from tracegen.errors import InputError
from tracegen.train.checkpoint import STATE_FILE, TRAINER_FILE, load_checkpoint


def write_fake_checkpoint(folder, state_bytes: bytes, trainer: object) -> None:
    folder.mkdir()
    (folder / STATE_FILE).write_bytes(state_bytes)
    (folder / TRAINER_FILE).write_text(json.dumps(trainer))


def test_corrupt_safetensors_file_is_a_one_line_input_error(tmp_path):
    write_fake_checkpoint(tmp_path / "ckpt", b"\x00\x01 not safetensors", {"format": "tracegen.trainer"})
    with pytest.raises(InputError, match="cannot read checkpoint") as info:
        load_checkpoint(tmp_path / "ckpt")
    assert "\n" not in str(info.value)


def test_trainer_state_without_its_fields_is_a_one_line_input_error(tmp_path):
    from safetensors.torch import save

    write_fake_checkpoint(tmp_path / "ckpt", save({}), {"format": "tracegen.trainer", "state": {"bogus": 1}})
    with pytest.raises(InputError, match="malformed trainer state"):
        load_checkpoint(tmp_path / "ckpt")
    (tmp_path / "ckpt" / TRAINER_FILE).write_text(json.dumps(["not", "a", "dict"]))
    with pytest.raises(InputError, match="not a tracegen trainer state"):
        load_checkpoint(tmp_path / "ckpt")
