"""Frozen config dataclasses as JSON and back, and FIELD=VALUE changes given on the command line."""

from __future__ import annotations

import dataclasses
import json
import typing


class ConfigError(ValueError):
    """Config values that do not fit the config's dataclass (a field it lacks)."""


def config_to_dict(config) -> dict:
    return dataclasses.asdict(config)


def config_from_dict(cls: type, values: dict):
    """Rebuilds a (nested) frozen config dataclass from `config_to_dict` output read back from JSON
    (lists become tuples again; nested dataclass fields are rebuilt by their declared type)."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(values) - names
    if unknown:
        raise ConfigError(f"{cls.__name__} has no fields {sorted(unknown)}; it was written by another version")

    def convert(hint, value):
        if dataclasses.is_dataclass(hint) and isinstance(value, dict):
            return config_from_dict(hint, value)
        if isinstance(value, list):
            return tuple(convert(None, v) for v in value)
        return value

    return cls(**{name: convert(hints.get(name), value) for name, value in values.items()})


def with_assignments(config, assignments: tuple[str, ...] | None, flag: str):
    """`config` (a frozen dataclass) with FIELD=VALUE assignments, VALUE read as JSON where it parses (0.1,
    256, [128, 64]) and as a string where not; a field the config lacks is refused, naming the flag."""
    fields = {f.name for f in dataclasses.fields(config)}
    values = dataclasses.asdict(config)
    for item in assignments or ():
        name, sep, text = item.partition("=")
        if not sep or name not in fields:
            raise ValueError(f"--{flag} {item!r}: give FIELD=VALUE with FIELD one of {sorted(fields)}")
        try:
            values[name] = json.loads(text)
        except json.JSONDecodeError:
            values[name] = text
    return config_from_dict(type(config), values)
