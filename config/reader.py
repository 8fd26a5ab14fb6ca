"""Strict reading of TOML tables: every key is checked for presence, type, shape and range.

A `Section` wraps one TOML table and remembers its key path, so every error names the
path (``wrist.toml: coefficients.v[1]``) and the offending value. `Section.finish()`
rejects keys that were never read, so a misspelt key is an error and not a silent default.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from wristctl.config.errors import ConfigError


def read_toml(path: Path) -> Section:
    """Parse a TOML file into a top-level `Section`; a missing or malformed file is a ConfigError."""
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    return Section(data, path.name, "")


class Section:
    """One TOML table with its key path; typed accessors that raise ConfigError naming the path."""

    def __init__(self, data: dict[str, Any], source: str, path: str) -> None:
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: {path or '<top>'} must be a table, got {data!r}")
        self._data = data
        self._source = source
        self._path = path
        self._used: set[str] = set()

    def where(self, key: str) -> str:
        """The full key path of `key` in this section, for messages."""
        sep = ": " if self._path.endswith(")") else "."
        return f"{self._source}: {self._path + sep if self._path else ''}{key}"

    def has(self, key: str) -> bool:
        return key in self._data

    def keys(self) -> list[str]:
        return list(self._data)

    def raw(self, key: str) -> Any:
        """A value left unparsed (for a caller that validates it itself); marks `key` as read."""
        return self._take(key)

    def raw_table(self, key: str) -> dict[str, Any]:
        """A sub-table left unparsed (for a plug-in to validate); marks `key` as read."""
        value = self._take(key)
        if not isinstance(value, dict):
            raise ConfigError(f"{self.where(key)}: must be a table, got {value!r}")
        return dict(value)

    def _take(self, key: str) -> Any:
        if key not in self._data:
            raise ConfigError(f"{self.where(key)}: missing key")
        self._used.add(key)
        return self._data[key]

    def section(self, key: str) -> Section:
        value = self._take(key)
        if not isinstance(value, dict):
            raise ConfigError(f"{self.where(key)}: must be a table, got {value!r}")
        return Section(value, self._source, f"{self._path + '.' if self._path else ''}{key}")

    def sections(self, key: str) -> list[Section]:
        """An array of tables (``[[key]]``)."""
        value = self._take(key)
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise ConfigError(f"{self.where(key)}: must be an array of tables, got {value!r}")
        base = f"{self._path + '.' if self._path else ''}{key}"
        return [Section(v, self._source, f"{base}[{i}]") for i, v in enumerate(value)]

    def string(self, key: str, choices: Sequence[str] | None = None) -> str:
        value = self._take(key)
        if not isinstance(value, str):
            raise ConfigError(f"{self.where(key)}: must be a string, got {value!r}")
        if choices is not None and value not in choices:
            raise ConfigError(f"{self.where(key)}: {value!r} is not one of {', '.join(choices)}")
        return value

    def strings(self, key: str) -> list[str]:
        value = self._take(key)
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{self.where(key)}: must be an array of strings, got {value!r}")
        return list(value)

    def boolean(self, key: str) -> bool:
        value = self._take(key)
        if not isinstance(value, bool):
            raise ConfigError(f"{self.where(key)}: must be true or false, got {value!r}")
        return value

    def integer(self, key: str, *, minimum: int | None = None, maximum: int | None = None) -> int:
        value = self._take(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{self.where(key)}: must be an integer, got {value!r}")
        _check_range(self.where(key), value, minimum, maximum)
        return value

    def number(
        self,
        key: str,
        *,
        positive: bool = False,
        nonnegative: bool = False,
        minimum: float | None = None,
        maximum: float | None = None,
    ) -> float:
        return _as_number(self.where(key), self._take(key), positive, nonnegative, minimum, maximum)

    def numbers(
        self,
        key: str,
        length: int | None = None,
        *,
        positive: bool = False,
        nonnegative: bool = False,
        increasing: bool = False,
        minimum: float | None = None,
        maximum: float | None = None,
    ) -> tuple[float, ...]:
        value = self._take(key)
        where = self.where(key)
        if not isinstance(value, list):
            raise ConfigError(f"{where}: must be an array of numbers, got {value!r}")
        if length is not None and len(value) != length:
            raise ConfigError(f"{where}: must have {length} elements, got {len(value)}: {value!r}")
        out = tuple(
            _as_number(f"{where}[{i}]", x, positive, nonnegative, minimum, maximum) for i, x in enumerate(value)
        )
        if increasing:
            for i in range(1, len(out)):
                if not out[i] > out[i - 1]:
                    raise ConfigError(
                        f"{where}: must be strictly increasing, but [{i - 1}] = {out[i - 1]!r} >= [{i}] = {out[i]!r}"
                    )
        return out

    def matrix(self, key: str, rows: int, cols: int, *, positive: bool = False) -> tuple[tuple[float, ...], ...]:
        value = self._take(key)
        where = self.where(key)
        if not isinstance(value, list) or len(value) != rows:
            n = len(value) if isinstance(value, list) else "not an array"
            raise ConfigError(f"{where}: must be {rows} rows of {cols} numbers, got {n} rows")
        out = []
        for i, row in enumerate(value):
            if not isinstance(row, list) or len(row) != cols:
                raise ConfigError(f"{where}[{i}]: must be an array of {cols} numbers, got {row!r}")
            out.append(
                tuple(_as_number(f"{where}[{i}][{j}]", x, positive, False, None, None) for j, x in enumerate(row))
            )
        return tuple(out)

    def finish(self) -> None:
        """Reject every key of this table that no accessor read."""
        unknown = sorted(set(self._data) - self._used)
        if unknown:
            raise ConfigError(
                f"{self.where(unknown[0])}: unknown key (value {self._data[unknown[0]]!r})"
                + (f"; also unknown: {', '.join(unknown[1:])}" if unknown[1:] else "")
            )


def _as_number(
    where: str,
    value: Any,
    positive: bool,
    nonnegative: bool,
    minimum: float | None,
    maximum: float | None,
) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(f"{where}: must be finite, got {value!r}")
    if positive and not x > 0:
        raise ConfigError(f"{where}: must be positive, got {value!r}")
    if nonnegative and not x >= 0:
        raise ConfigError(f"{where}: must be non-negative, got {value!r}")
    _check_range(where, x, minimum, maximum)
    return x


def _check_range(where: str, x: float, lo: float | None, hi: float | None) -> None:
    if lo is not None and x < lo:
        raise ConfigError(f"{where}: {x!r} is below the minimum {lo!r}")
    if hi is not None and x > hi:
        raise ConfigError(f"{where}: {x!r} is above the maximum {hi!r}")
