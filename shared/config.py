"""Typed loading of the project's TOML files (parameters, scenarios, service configs).

One loader for every typed file: the decode is done by msgspec against the declared Struct, and every
failure comes back as a :class:`ConfigError` whose message names the file, the field and the reason,
e.g. ``scenarios/step_dry.toml: $.ground.mu_nominal: Expected `float`, got `str```.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import TypeVar

import msgspec

T = TypeVar("T")

_AT = re.compile(r"^(?P<reason>.*?)(?: - at `(?P<field>[^`]*)`)?$", re.S)
_NAMED = re.compile(r"^([A-Za-z_][A-Za-z_0-9]*): (.*)$", re.S)


class ConfigError(ValueError):
    """A typed file could not be read: ``file``, ``field`` (JSON path, ``$`` for the root) and ``reason``."""

    def __init__(self, file: str, field: str, reason: str) -> None:
        super().__init__(f"{file}: {field}: {reason}")
        self.file = file
        self.field = field
        self.reason = reason


def decode_toml(data: bytes | str, cls: type[T], *, source: str) -> T:
    """Decode TOML text into ``cls``; raise :class:`ConfigError` naming ``source``, the field and why."""
    try:
        return msgspec.toml.decode(data, type=cls)
    except msgspec.ValidationError as exc:
        m = _AT.match(str(exc))
        assert m is not None
        field, reason = m.group("field") or "$", m.group("reason")
        # A cross-field check in a Struct's __post_init__ names its own field: "name: reason".
        sub = _NAMED.match(reason)
        if sub is not None:
            field, reason = f"{field}.{sub.group(1)}", sub.group(2)
        raise ConfigError(source, field, reason) from exc
    except msgspec.DecodeError as exc:
        raise ConfigError(source, "$", f"not valid TOML: {exc}") from exc


def load_toml(file: str | os.PathLike[str], cls: type[T]) -> T:
    """Read and decode a TOML file into ``cls`` (see :func:`decode_toml`)."""
    path = Path(file)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(str(path), "$", f"cannot read: {exc.strerror or exc}") from exc
    return decode_toml(data, cls, source=str(path))
