"""Parameter files beyond the shipped one: override files, the identification vector q, and writing a set.

* :func:`load_params_file` reads a full parameter file (``roller_22t.toml``'s format) *or* an override file
  holding only some sections/fields; the override is merged onto the shipped set and validated as a whole,
  so every error still names the file and the field.
* :func:`with_q` puts the eight identified parameters (:data:`uarr.shared.model.dynamics.Q_NAMES`) into a
  parameter set; :func:`uarr.shared.model.dynamics.nominal_q` takes them out.
* :func:`render_params_file` writes a *full* file from a base file's text, changing only the given fields and
  keeping every other line, comment and source note (tomlkit), so the simulator, the controller
  (``load_params``) and a reader of the sources all see one complete, annotated file.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import msgspec
import tomlkit

from uarr.shared.config import ConfigError, decode_toml
from uarr.shared.model.dynamics import N_Q, Q_NAMES
from uarr.shared.model.params import DEFAULT_FILE, VehicleParams

# section of each identified parameter in the file
Q_SECTIONS: dict[str, str] = {
    "cy_front": "tyre",
    "cy_rear": "tyre",
    "cx_front": "tyre",
    "cx_rear": "tyre",
    "iz_front_kgm2": "body",
    "iz_rear_kgm2": "body",
    "lf2_m": "body",
    "lr2_m": "body",
}


def _merge(base: dict[str, Any], over: Mapping[str, Any], *, file: str, at: str = "$") -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if k not in base:
            raise ConfigError(file, f"{at}.{k}" if at != "$" else k, "unknown field (not in the parameter set)")
        if isinstance(base[k], dict):
            if not isinstance(v, Mapping):
                raise ConfigError(file, f"{at}.{k}", "expected a table")
            out[k] = _merge(base[k], v, file=file, at=f"{at}.{k}")
        else:
            out[k] = v
    return out


def load_params_file(file: str | os.PathLike[str], *, base: str | os.PathLike[str] = DEFAULT_FILE) -> VehicleParams:
    """A full parameter file or an override file (merged onto ``base``), validated as one parameter set."""
    path = Path(file)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(str(path), "$", f"cannot read: {exc.strerror or exc}") from exc
    try:
        over = msgspec.toml.decode(text)
    except msgspec.DecodeError as exc:
        raise ConfigError(str(path), "$", f"not valid TOML: {exc}") from exc
    base_doc = msgspec.toml.decode(Path(base).read_text())
    merged = _merge(base_doc, over, file=str(path))
    return decode_toml(tomlkit.dumps(merged), VehicleParams, source=str(path))


def with_q(params: VehicleParams, *, q: Any) -> VehicleParams:
    """``params`` with the eight identification parameters set from ``q`` (ordered as Q_NAMES)."""
    if len(q) != N_Q:
        raise ValueError(f"q must have {N_Q} entries ({', '.join(Q_NAMES)}), got {len(q)}")
    values = {n: float(v) for n, v in zip(Q_NAMES, q, strict=True)}
    tyre = msgspec.structs.replace(params.tyre, **{n: values[n] for n in Q_NAMES if Q_SECTIONS[n] == "tyre"})
    body = msgspec.structs.replace(params.body, **{n: values[n] for n in Q_NAMES if Q_SECTIONS[n] == "body"})
    out = params.replace(tyre=tyre, body=body)
    # the sections' cross-field checks (geometry) run in __post_init__, which replace() skips: validate
    return msgspec.convert(msgspec.to_builtins(out), VehicleParams)


def render_params_file(base_text: str, *, changes: Mapping[str, float], note: str, source: str = "") -> str:
    """The text of ``base_text`` with the fields ``changes`` (Q_NAMES, or ``section.field``) set to six
    significant digits, each with the comment ``note`` (its source), every other line unchanged. The result is
    validated before return."""
    doc = tomlkit.parse(base_text)
    for name, value in changes.items():
        section, field = name.split(".", 1) if "." in name else (Q_SECTIONS.get(name, ""), name)
        table = doc.get(section)
        if table is None or field not in table:
            raise ConfigError(source or "<params>", f"{section}.{field}", "no such field in the base file")
        item = tomlkit.item(float(f"{float(value):.6g}"))  # six significant digits: the file is for people too
        item.comment(note)
        table[field] = item
    text = tomlkit.dumps(doc)
    decode_toml(text, VehicleParams, source=source or "<rendered params>")
    return text
