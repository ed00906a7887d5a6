"""The command line of every service process: ``uarr service NAME [--config FILE] [--set field=value ...]
[--connect ENDPOINT] [--mode peer|client] [--vehicle ID]``. The config is the service's typed Struct,
read from TOML and overridden field by field; errors name the file, the field and why."""

from __future__ import annotations

import argparse
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

import msgspec

from uarr.shared.bus import DEFAULT_ENDPOINT, BusConfig
from uarr.shared.config import ConfigError

T = TypeVar("T")


def service_parser(name: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"uarr service {name}", description=f"the {name} service")
    p.add_argument("--config", help="the service's TOML config file")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override one config field")
    p.add_argument(
        "--connect", action="append", default=None, help=f"zenoh endpoint to join (default {DEFAULT_ENDPOINT})"
    )
    p.add_argument("--listen", action="append", default=None, help="zenoh endpoint to listen on (peer mode)")
    p.add_argument("--mode", choices=("peer", "client"), default="peer")
    p.add_argument("--vehicle", default="roller1", help="vehicle id: the key prefix uarr/<vehicle>/")
    p.add_argument(
        "--zenoh-config",
        default="",
        help="zenoh JSON5 file the session starts from (user/password, TLS: deploy/zenoh/service-client.json5)",
    )
    return p


def parse_service_args(name: str, argv: Sequence[str] | None) -> argparse.Namespace:
    args = service_parser(name).parse_args(argv)
    args.bus = BusConfig(
        mode=args.mode,
        connect=tuple(args.connect or (DEFAULT_ENDPOINT,)),
        listen=tuple(args.listen or ("tcp/127.0.0.1:0",)),
        vehicle=args.vehicle,
        config_file=args.zenoh_config,
    )
    return args


def _value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare string


def load_config(file: str | None, cls: type[T], overrides: Sequence[str] = ()) -> T:
    """``cls`` from the TOML ``file`` (or its defaults) with ``field=value`` overrides (TOML values)."""
    source = file or "<defaults>"
    data: dict[str, Any] = {}
    if file:
        try:
            data = tomllib.loads(Path(file).read_text())
        except OSError as exc:
            raise ConfigError(source, "$", f"cannot read: {exc.strerror or exc}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(source, "$", f"not valid TOML: {exc}") from exc
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError("--set", item, "expected FIELD=VALUE")
        data[key.strip()] = _value(text.strip())
    try:
        return msgspec.convert(data, cls)
    except msgspec.ValidationError as exc:
        reason, _, at = str(exc).partition(" - at ")
        raise ConfigError(source, at.strip("`") or "$", reason) from exc
