"""Generic loader of frozen config dataclasses: nested dicts, YAML files and ``--set`` overrides.

Strict by design: an unknown key, a value of the wrong type or a value that a
config's ``__post_init__`` rejects raises :class:`ConfigError` whose message
names the full dotted path of the offending key, so a typo in a YAML file or
on the command line never silently falls back to a default.
Every config's ``__post_init__`` validates through :func:`require` (one call
per rule, the message as the user reads it); no config raises by hand.
A config may list in ``MERGED_SECTIONS`` (a ``ClassVar``) former sub-sections
whose keys are now its own: the old spelling is refused with the new key's
name (``'probe.labels.window' is now 'probe.window'``).

Supported field types: ``int``, ``float``, ``bool``, ``str``, ``enum.Enum``
subclasses (given by value or by name), ``tuple[T, ...]`` and ``tuple[A, B]``,
``X | None`` and nested config dataclasses.
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

from common.input_error import InputError

T = TypeVar("T")

_TRUE_STRINGS = frozenset({"true", "yes", "on", "1"})
_FALSE_STRINGS = frozenset({"false", "no", "off", "0"})


class ConfigError(InputError):
    """A config value, key or file is wrong; the message names the key and what would be accepted."""


def require(ok: bool, message: str) -> None:
    """Raise :class:`ConfigError` with ``message`` unless ``ok``: the one way a config's ``__post_init__`` validates.

    ``message`` is the whole one-line error (it names the key, e.g. ``"probe.window must be >= 1, got 0"``);
    the loader prefixes the section path where the message does not already start with it.
    """
    if not ok:
        raise ConfigError(message)


def _where(path: str) -> str:
    return path if path else "<root>"


def _coerce_scalar(value: Any, kind: type, path: str) -> Any:
    if kind is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in _TRUE_STRINGS | _FALSE_STRINGS:
            return value.strip().lower() in _TRUE_STRINGS
        raise ConfigError(f"{_where(path)}: expected a bool (true/false), got {value!r}")
    if kind is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            try:
                return int(value.strip())
            except ValueError:
                pass
        raise ConfigError(f"{_where(path)}: expected an int, got {value!r}")
    if kind is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value.strip())
            except ValueError:
                pass
        raise ConfigError(f"{_where(path)}: expected a float, got {value!r}")
    if kind is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{_where(path)}: expected a string, got {value!r}")
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        if isinstance(value, kind):
            return value
        for member in kind:
            if value == member.value or (isinstance(value, str) and value == member.name):
                return member
        valid = ", ".join(repr(m.value) for m in kind)
        raise ConfigError(f"{_where(path)}: {value!r} is not a valid {kind.__name__}; valid: {valid}")
    raise ConfigError(f"{_where(path)}: unsupported field type {kind!r}")


def _coerce(value: Any, hint: Any, path: str) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, path)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0] if len(errors) == 1 else f"{_where(path)}: {value!r} matches none of {hint}")
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{_where(path)}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{_where(path)}: expected a list of {len(args)} items, got {len(value)}")
        return tuple(_coerce(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if isinstance(value, hint):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{_where(path)}: expected a mapping for {hint.__name__}, got {value!r}")
        return from_dict(hint, value, path)
    return _coerce_scalar(value, hint, path)


def from_dict(cls: type[T], data: Mapping[str, Any], path: str = "") -> T:
    """Build the config dataclass ``cls`` from a nested mapping; missing keys take their defaults.

    Raises ConfigError for an unknown key (listing the valid ones), a value of
    the wrong type, or a value that the dataclass's ``__post_init__`` rejects.
    """
    if not (dataclasses.is_dataclass(cls) and isinstance(cls, type)):
        raise TypeError(f"{cls!r} is not a dataclass type")
    if not isinstance(data, Mapping):
        raise ConfigError(f"{_where(path)}: expected a mapping for {cls.__name__}, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        key = f"{path}.{unknown[0]}" if path else str(unknown[0])
        if unknown[0] in getattr(cls, "MERGED_SECTIONS", ()):
            raise ConfigError(_merged_section_message(key, data[unknown[0]], path))
        raise ConfigError(f"unknown config key {key!r}; valid keys of {cls.__name__}: {', '.join(sorted(fields))}")
    kwargs = {name: _coerce(value, hints[name], f"{path}.{name}" if path else name) for name, value in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as err:
        message = str(err)
        # A config whose own messages name their dotted key (``probe.window must be >= 1``) is not prefixed again.
        raise ConfigError(f"{path}: {message}" if path and not message.startswith(f"{path}.") else message) from None


def _merged_section_message(key: str, value: Any, path: str) -> str:
    """The error for a former sub-section (a config's ``MERGED_SECTIONS``) whose keys moved up one level."""
    section = path or "the top level"
    if isinstance(value, Mapping) and value:
        inner = str(next(iter(value)))
        new = f"{path}.{inner}" if path else inner
        return f"config key '{key}.{inner}' is now {new!r}: the keys of {key!r} are keys of {section} itself"
    return f"config key {key!r} is gone: its keys are keys of {section} itself"


def to_dict(config: Any) -> dict[str, Any]:
    """Plain nested dict of a config (enums as their values, tuples as lists): YAML/JSON ready."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value) if f.init}
        if isinstance(value, enum.Enum):
            return value.value
        if isinstance(value, tuple):
            return [plain(v) for v in value]
        return value

    return plain(config)


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split one ``a.b.c=value`` override into its key path and a YAML-parsed value."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError(f"override {text!r} is not of the form section.key=value")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as err:
        raise ConfigError(f"override {text!r}: value is not valid YAML ({err})") from None
    return key.split("."), value


def apply_overrides(data: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Return a deep copy of ``data`` with each ``a.b=value`` override set (later ones win)."""

    def copy(node: Any) -> Any:
        return {k: copy(v) for k, v in node.items()} if isinstance(node, Mapping) else node

    result: dict[str, Any] = copy(data)
    for text in overrides:
        keys, value = parse_override(text)
        node = result
        for depth, key in enumerate(keys[:-1]):
            child = node.setdefault(key, {})
            if not isinstance(child, dict):
                where = ".".join(keys[: depth + 1])
                raise ConfigError(f"override {text!r}: {where!r} is a value, not a section")
            node = child
        node[keys[-1]] = value
    return result


def read_mapping(path: str | Path, what: str = "config file") -> Mapping[str, Any]:
    """The mapping a YAML file holds (an empty file: an empty one); ConfigError naming ``what`` and the file
    when it cannot be read, is not YAML or holds something else (a sweep file and its base use it too)."""
    file = Path(path)
    try:
        data = yaml.safe_load(file.read_text()) or {}
    except OSError as err:
        raise ConfigError(f"cannot read {what} {str(file)!r}: {err.strerror}") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{what} {str(file)!r} is not valid YAML: {' '.join(str(err).split())}") from None
    if not isinstance(data, Mapping):
        raise ConfigError(f"{what} {str(file)!r} must hold a mapping at the top level")
    return data


def load_yaml(cls: type[T], path: str | Path | None = None, overrides: Sequence[str] = ()) -> T:
    """Load ``cls`` from a YAML file (or only defaults when ``path`` is None), then apply overrides."""
    data = {} if path is None else read_mapping(path)
    return from_dict(cls, apply_overrides(data, overrides))


def with_overrides(config: T, overrides: Sequence[str]) -> T:
    """A copy of an existing config with ``a.b=value`` overrides applied and re-validated."""
    return from_dict(type(config), apply_overrides(to_dict(config), overrides))
