"""Reading TOML configuration with errors that name the file, the key and the reason.

Every config Tandem reads (airframes, gains, scenarios) goes through `ConfigReader`, so a
bad file is refused the same way everywhere: ``ConfigError: configs/x.toml: mass.value:
must be > 0 (got -1)`` and nothing is applied.
"""

from __future__ import annotations

import copy
import functools
import math
import tomllib
from pathlib import Path
from typing import Any

_MISSING = object()


class ConfigError(ValueError):
    """A configuration file was refused; carries the file, the dotted key and the reason."""

    def __init__(self, file: str | Path, key: str, reason: str):
        self.file = str(file)
        self.key = key
        self.reason = reason
        # a key from the input itself (a gain family named in a recording) is shown quoted when
        # it holds a newline or other unprintable characters: the message stays one line
        shown = key if key.isprintable() else repr(key)
        super().__init__(f"{self.file}: {shown or '<file>'}: {reason}")


def load_toml(path: str | Path) -> dict:
    """The file's tables, a fresh copy for the caller. A flight's set-up reads the same airframe
    and gain files several times (scenario check, vehicle, controller, descent law) and a campaign
    worker thousands of times: the parse is cached by the file's bytes, so an edited file is
    parsed again and an unchanged one costs a read and a copy."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read()
        return copy.deepcopy(_parse(data))
    except FileNotFoundError:
        raise ConfigError(path, "", "file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "", f"not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        # tomllib decodes the bytes itself and lets this through (found by fuzz/fuzz_scenario.py)
        raise ConfigError(path, "", f"not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    except OSError as exc:
        raise ConfigError(path, "", f"cannot read: {exc.strerror or exc}") from None


@functools.lru_cache(maxsize=64)
def _parse(data: bytes) -> dict:
    """tomllib.load's parse of the bytes (it decodes them as UTF-8 the same way); callers get a
    copy (load_toml), never this dict."""
    return tomllib.loads(data.decode())


class ConfigReader:
    """Typed access to a nested TOML table, remembering where each value came from."""

    def __init__(self, data: dict, file: str | Path, prefix: str = ""):
        self.data = data
        self.file = str(file)
        self.prefix = prefix
        self._used: set[str] = set()

    def _key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str, reason: str) -> ConfigError:
        return ConfigError(self.file, self._key(name), reason)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        self._used.add(name)
        if name not in self.data:
            if default is _MISSING:
                raise self.error(name, "required key is missing")
            return default
        return self.data[name]

    def table(self, name: str, required: bool = True) -> "ConfigReader":
        value = self.raw(name, _MISSING if required else {})
        if not isinstance(value, dict):
            raise self.error(name, f"must be a table (got {type(value).__name__})")
        return ConfigReader(value, self.file, self._key(name))

    def tables(self, name: str) -> list["ConfigReader"]:
        value = self.raw(name, [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.error(name, "must be an array of tables")
        return [ConfigReader(v, self.file, f"{self._key(name)}[{i}]") for i, v in enumerate(value)]

    def number(self, name: str, default: Any = _MISSING, *, min: float | None = None,
               max: float | None = None, strict_min: bool = False) -> float:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(name, f"must be a number (got {value!r})")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(name, f"must be finite (got {value})")
        if min is not None and (value <= min if strict_min else value < min):
            raise self.error(name, f"must be {'>' if strict_min else '>='} {min} (got {value:g})")
        if max is not None and value > max:
            raise self.error(name, f"must be <= {max} (got {value:g})")
        return value

    def integer(self, name: str, default: Any = _MISSING, *, min: int | None = None,
                max: int | None = None) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"must be an integer (got {value!r})")
        if min is not None and value < min:
            raise self.error(name, f"must be >= {min} (got {value})")
        if max is not None and value > max:
            raise self.error(name, f"must be <= {max} (got {value})")
        return value

    def vector(self, name: str, length: int, default: Any = _MISSING, *,
               min: float | None = None, strict_min: bool = False) -> list[float]:
        value = self.raw(name, default)
        if not isinstance(value, list) or len(value) != length:
            raise self.error(name, f"must be a list of {length} numbers (got {value!r})")
        out = []
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise self.error(name, f"must be a list of {length} finite numbers (got {value!r})")
            if min is not None and (v <= min if strict_min else v < min):
                raise self.error(name, f"every element must be {'>' if strict_min else '>='} {min} (got {value!r})")
            out.append(float(v))
        return out

    def string(self, name: str, default: Any = _MISSING, *, choices: list[str] | None = None) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str):
            raise self.error(name, f"must be a string (got {value!r})")
        if choices is not None and value not in choices:
            raise self.error(name, f"must be one of {', '.join(choices)} (got {value!r})")
        return value

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false (got {value!r})")
        return value

    def reject_unknown(self) -> None:
        """Refuse keys nobody read: a typo must not be silently ignored."""
        unknown = sorted(set(self.data) - self._used)
        if unknown:
            raise self.error(unknown[0], "unknown key" + (f" (also: {', '.join(unknown[1:])})" if len(unknown) > 1 else ""))


def read_family(path: str | Path, family: str, families) -> ConfigReader:
    """The table `family` of the gain file `path`: every controller's gain file holds one
    table per scenario family; an unknown family is refused with the file and the names known."""
    path = Path(path)
    if family not in families:
        raise ConfigError(path, family, f"unknown gain family (known: {', '.join(families)})")
    return ConfigReader(load_toml(path), path).table(family)
