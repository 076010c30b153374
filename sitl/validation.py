"""Small helpers that check YAML data and raise errors naming the file, field and reason."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from frames.safe_input import YamlLimitError, did_you_mean, file_size_problem, parse_yaml, short_repr
from frames.safe_input import yaml_error_text as yaml_error_text  # re-exported (was defined here)


class ConfigError(ValueError):
    """A data file (vehicle model, scenario, parameters) is invalid: names file, field and reason."""

    user_error = True      # swarm_cli prints it as one line, exit 2

    def __init__(self, path: str | Path, field: str, reason: str) -> None:
        self.path, self.field, self.reason = str(path), field, reason
        super().__init__(f"{path}: {field}: {reason}")


def load_yaml_mapping(path: Path) -> dict[str, Any]:
    """Read a YAML file that must hold a mapping at the top level."""
    if not path.is_file():
        raise ConfigError(path, "<file>", "file not found")
    too_big = file_size_problem(path.stat().st_size)
    if too_big:
        raise ConfigError(path, "<file>", too_big)
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise ConfigError(path, "<file>", f"not UTF-8 text (line {line}, byte 0x{raw[exc.start]:02x})") from None
    try:
        data, _ = parse_yaml(text)
    except YamlLimitError as exc:
        raise ConfigError(path, "<file>", f"refused: {yaml_error_text(exc)}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(path, "<file>", f"not valid YAML ({yaml_error_text(exc)})") from None
    if not isinstance(data, dict):
        raise ConfigError(path, "<file>", "top level must be a mapping of field: value")
    return data


class Fields:
    """Reads typed fields out of one mapping, reporting errors with a dotted field path."""

    def __init__(self, path: str | Path, data: dict[str, Any], prefix: str = "") -> None:
        self.path, self.data, self.prefix = path, data, prefix

    def name(self, key: str) -> str:
        return f"{self.prefix}{key}"

    def fail(self, key: str, reason: str) -> ConfigError:
        return ConfigError(self.path, self.name(key), reason)

    def number(self, key: str, default: float | None = None, lo: float | None = None,
               hi: float | None = None, positive: bool = False) -> float:
        if key not in self.data:
            if default is None:
                raise self.fail(key, "required field is missing")
            return float(default)
        value = self.data[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"must be a number, got {short_repr(value)}")
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(key, f"must be finite, got {short_repr(value)}")
        if positive and value <= 0:
            raise self.fail(key, f"must be > 0, got {short_repr(value)}")
        if lo is not None and value < lo:
            raise self.fail(key, f"must be >= {lo}, got {short_repr(value)}")
        if hi is not None and value > hi:
            raise self.fail(key, f"must be <= {hi}, got {short_repr(value)}")
        return value

    def vector(self, key: str, length: int, default: list[float] | None = None) -> list[float]:
        if key not in self.data:
            if default is None:
                raise self.fail(key, "required field is missing")
            return list(default)
        value = self.data[key]
        if not isinstance(value, (list, tuple)) or len(value) != length:
            raise self.fail(key, f"must be a list of {length} numbers, got {short_repr(value)}")
        out = []
        for item in value:
            if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(item):
                raise self.fail(key, f"must be a list of {length} finite numbers, got {short_repr(value)}")
            out.append(float(item))
        return out

    def string(self, key: str, default: str | None = None, choices: tuple[str, ...] | None = None) -> str:
        if key not in self.data:
            if default is None:
                raise self.fail(key, "required field is missing")
            return default
        value = self.data[key]
        if not isinstance(value, str) or not value:
            raise self.fail(key, f"must be a non-empty string, got {short_repr(value)}")
        if choices is not None and value not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}; got {short_repr(value)}"
                                f"{did_you_mean(value, choices)}")
        return value

    def mapping(self, key: str, required: bool = False) -> Fields:
        if key not in self.data:
            if required:
                raise self.fail(key, "required field is missing")
            return Fields(self.path, {}, f"{self.name(key)}.")
        value = self.data[key]
        if not isinstance(value, dict):
            raise self.fail(key, f"must be a mapping, got {short_repr(value)}")
        return Fields(self.path, value, f"{self.name(key)}.")

    def items(self, key: str) -> list[Fields]:
        value = self.data.get(key, [])
        if value is None:
            return []
        if not isinstance(value, list):
            raise self.fail(key, f"must be a list, got {short_repr(value)}")
        out = []
        for i, item in enumerate(value):
            if not isinstance(item, dict):
                raise ConfigError(self.path, f"{self.name(key)}[{i}]", f"must be a mapping, got {short_repr(item)}")
            out.append(Fields(self.path, item, f"{self.name(key)}[{i}]."))
        return out

    def reject_unknown(self, allowed: set[str]) -> None:
        for key in self.data:
            if key not in allowed:
                raise self.fail(short_repr(key) if not isinstance(key, str) else key,
                                f"unknown field{did_you_mean(key, allowed)} (allowed: {', '.join(sorted(allowed))})")
