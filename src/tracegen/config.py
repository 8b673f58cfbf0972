"""Typed dataclass configs: named presets, YAML files, and ``key=value`` overrides.

Every component's config is a frozen dataclass. This module gives them one common way to be
built from a preset name, a YAML file or a YAML shipped with the package (``tracegen/configs/``, e.g.
``model/paper.yaml``), overridden from the command line (``a.b=3``), and written back to JSON/YAML.
Nested dataclass fields are addressed with dots.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import json
import math
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path, PurePosixPath
from typing import Any, TypeVar

import yaml

from tracegen.errors import ConfigError

C = TypeVar("C")


def to_dict(config: Any) -> dict[str, Any]:
    """A dataclass config as plain JSON-able data (tuples become lists)."""
    if not dataclasses.is_dataclass(config):
        raise ConfigError(f"to_dict: expected a dataclass config, got {type(config).__name__}")

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, (tuple, list)):
            return [plain(v) for v in value]
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        return value

    return plain(config)


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    """Convert ``value`` (from YAML/JSON/CLI) to the field's annotated type."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if annotation is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(f"{where}: {value!r} matches none of {annotation}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: {value!r} is not one of {list(args)}")
        return value
    if dataclasses.is_dataclass(annotation):
        if isinstance(value, annotation):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping for {annotation.__name__}, got {value!r}")
        return from_dict(annotation, value, where=where)
    if origin in (tuple, list, Sequence) or annotation in (tuple, list):
        if isinstance(value, str):
            value = [v for v in value.split(",") if v != ""]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
            pairs = enumerate(zip(value, args, strict=True))
            return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in pairs)
        item = args[0] if args else Any
        out = [_coerce(v, item, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple or annotation is tuple else out
    if origin is dict or annotation is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        return dict(value)
    if annotation is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "1", "yes", "on"):
            return True
        if isinstance(value, str) and value.lower() in ("false", "0", "no", "off"):
            return False
        raise ConfigError(f"{where}: expected true/false, got {value!r}")
    if annotation is int:
        if isinstance(value, bool):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        try:
            as_float = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected an integer, got {value!r}") from None
        if not math.isfinite(as_float) or as_float != int(as_float):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return int(as_float)
    if annotation is float:
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected a number, got {value!r}") from None
    if annotation is str:
        if not isinstance(value, (str, int, float)):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return str(value)
    if annotation is Path:
        return Path(value)
    return value


def from_dict(cls: type[C], data: Mapping[str, Any], where: str | None = None) -> C:
    """Build dataclass ``cls`` from a mapping, checking names and types; missing keys keep defaults."""
    where = where or cls.__name__
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; known: {sorted(fields)}")
    kwargs = {k: _coerce(v, hints[k], f"{where}.{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where}: {err}") from None


def apply_overrides(config: C, overrides: Sequence[str] | Mapping[str, Any]) -> C:
    """Return a copy of ``config`` with ``["a.b=1", ...]`` (or ``{"a.b": 1}``) applied.

    Values are parsed as YAML scalars (``3``, ``0.5``, ``true``, ``[1, 2]``) and then coerced to
    the field type, so a bad value fails with the dotted key in the message.
    """
    if isinstance(overrides, Mapping):
        items = list(overrides.items())
    else:
        items = []
        for text in overrides:
            if "=" not in text:
                raise ConfigError(f"override {text!r}: expected key=value")
            key, raw = text.split("=", 1)
            try:
                value = yaml.safe_load(raw) if raw != "" else ""
            except yaml.YAMLError:
                value = raw
            items.append((key.strip(), value))
    data = to_dict(config)
    for key, value in items:
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            if not isinstance(node, dict) or part not in node or not isinstance(node[part], dict):
                raise ConfigError(f"override {key!r}: {part!r} is not a config section")
            node = node[part]
        if parts[-1] not in node:
            raise ConfigError(f"override {key!r}: unknown key {parts[-1]!r}; known: {sorted(node)}")
        node[parts[-1]] = value
    return checked(from_dict(type(config), data))


def load_yaml(cls: type[C], path: str | Path) -> C:
    """Read a config of type ``cls`` from a YAML (or JSON) file."""
    from tracegen.io import read_text

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {path}: not found")
    text = read_text(path, "config")
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"config file {path}: not valid YAML ({str(err).splitlines()[0]})") from None
    if not isinstance(data, Mapping):
        raise ConfigError(f"config file {path}: expected a mapping at the top level")
    return checked(from_dict(cls, data, where=str(path)))


def checked(config: C) -> C:
    """``config`` after :func:`tracegen.validate.config_values` (finite numbers, declared ranges)."""
    from tracegen.validate import config_values

    config_values(config)
    return config


def save_json(config: Any, path: str | Path) -> None:
    """Write a config as indented JSON (atomically: temp file, then rename)."""
    from tracegen.io import atomic_write_text

    atomic_write_text(Path(path), json.dumps(to_dict(config), indent=2, sort_keys=True) + "\n")


PACKAGED_CONFIGS = "configs"
"""The folder of YAML configs shipped inside the ``tracegen`` package."""


def packaged_config(name: str) -> Path | None:
    """The shipped config ``tracegen/configs/<name>`` (``"model/paper.yaml"``), or None if there is none.

    Read through :mod:`importlib.resources`; the package is installed unzipped, so the result is a path.
    """
    parts = PurePosixPath(str(name)).parts
    if not parts or ".." in parts or PurePosixPath(str(name)).is_absolute():
        return None
    node = importlib.resources.files("tracegen").joinpath(PACKAGED_CONFIGS, *parts)
    return Path(str(node)) if node.is_file() else None


def resolve(
    cls: type[C],
    presets: Mapping[str, Callable[[], C]],
    name_or_path: str | Path,
    overrides: Sequence[str] = (),
) -> C:
    """A preset by name (``"tiny"``), a YAML file path, or a shipped YAML (:func:`packaged_config`),
    then ``key=value`` overrides. A file path wins over a shipped YAML of the same name."""
    text = str(name_or_path)
    shipped = None if Path(text).is_file() else packaged_config(text)
    if text in presets:
        config = presets[text]()
    elif shipped is not None:
        config = load_yaml(cls, shipped)
    elif text.endswith((".yaml", ".yml", ".json")) or Path(text).is_file():
        config = load_yaml(cls, text)
    else:
        raise ConfigError(f"config {text!r}: not a preset ({', '.join(sorted(presets))}) nor a YAML file")
    return apply_overrides(config, overrides) if overrides else config
