"""The config plumbing around the pydantic models of ``common.config_model``: YAML files, ``--set`` overrides
and one-line errors.

Strict by design: an unknown key, a value of the wrong type or a value out of its bounds raises
:class:`ConfigError` whose message names the full dotted key and what is accepted (``probe.window must be
>= 1, got 0``), so a typo in a YAML file or on the command line never silently falls back to a default.
pydantic validates; :func:`error_message` turns the first error of its ``ValidationError`` into that line.
A config's cross-field rules validate through :func:`require` (one call per rule, the message as the user
reads it). A config may list in ``MERGED_SECTIONS`` former sub-sections whose keys are now its own: the old
spelling is refused with the new key's name (``'probe.labels.window' is now 'probe.window'``).
"""

from __future__ import annotations

import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from common.input_error import InputError

T = TypeVar("T", bound=BaseModel)


class ConfigError(InputError):
    """A config value, key or file is wrong; the message names the key and what would be accepted."""


def require(ok: bool, message: str) -> None:
    """Raise :class:`ConfigError` with ``message`` unless ``ok``: the one way a config's cross-field rule validates.

    ``message`` is the whole one-line error (it names the key, e.g. ``"probe.window must be >= 1, got 0"``);
    the loader prefixes the section path where the message does not already start with it.
    """
    if not ok:
        raise ConfigError(message)


_EXPECTED = {"int": "an int", "float": "a float", "bool": "a bool (true/false)", "string": "a string",
             "tuple": "a list", "list": "a list"}
_BOUNDS = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}


def _model_at(cls: type[BaseModel], loc: Sequence[int | str]) -> type[BaseModel] | None:
    """The config class that ``loc`` (field names from ``cls`` down) points to, None where it is no config."""
    node: Any = cls
    for part in loc:
        if not (isinstance(node, type) and issubclass(node, BaseModel)) or part not in node.model_fields:
            return None
        node = node.model_fields[str(part)].annotation
        if typing.get_origin(node) in (typing.Union, types.UnionType):
            node = next((a for a in typing.get_args(node) if a is not type(None)), None)
    return node if isinstance(node, type) and issubclass(node, BaseModel) else None


def _dotted(prefix: str, loc: Sequence[int | str]) -> str:
    path = prefix
    for part in loc:
        path = f"{path}[{part}]" if isinstance(part, int) else (f"{path}.{part}" if path else str(part))
    return path


def _number(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _accepted_range(owner: type[BaseModel] | None, name: Any, ctx: Mapping[str, Any]) -> str:
    """``>= 1``, ``lie in [0, 1)`` or ``lie in 0..19``: the bounds of field ``name`` of ``owner``."""
    bounds = dict(ctx)
    field = owner.model_fields.get(str(name)) if owner is not None else None
    if field is not None:
        bounds = {key: getattr(m, key) for m in field.metadata for key in _BOUNDS if hasattr(m, key)}
    low = next(((k, v) for k, v in bounds.items() if k in ("ge", "gt")), None)
    high = next(((k, v) for k, v in bounds.items() if k in ("le", "lt")), None)
    if low is None or high is None:
        key, value = low or high or next(iter(ctx.items()))
        return f"be {_BOUNDS[key]} {_number(value)}"
    if field is not None and field.annotation is int and low[0] == "ge" and high[0] == "le":
        return f"lie in {low[1]}..{high[1]}"
    return (f"lie in {'[' if low[0] == 'ge' else '('}{_number(low[1])}, "
            f"{_number(high[1])}{']' if high[0] == 'le' else ')'}")


def _merged_section_message(key: str, value: Any, path: str) -> str:
    """The error for a former sub-section (a config's ``MERGED_SECTIONS``) whose keys moved up one level."""
    section = path or "the top level"
    if isinstance(value, Mapping) and value:
        inner = str(next(iter(value)))
        new = f"{path}.{inner}" if path else inner
        return f"config key '{key}.{inner}' is now {new!r}: the keys of {key!r} are keys of {section} itself"
    return f"config key {key!r} is gone: its keys are keys of {section} itself"


def error_message(err: ValidationError, cls: type[BaseModel], prefix: str = "") -> str:
    """The one-line message of the first error of ``err``, raised validating ``cls`` mounted at ``prefix``."""
    first = err.errors(include_url=False)[0]
    kind, loc, value, ctx = first["type"], first["loc"], first.get("input"), first.get("ctx") or {}
    key, owner = _dotted(prefix, loc) or "<root>", _model_at(cls, loc[:-1]) if loc else None
    if kind == "extra_forbidden" and owner is not None:
        if loc[-1] in getattr(owner, "MERGED_SECTIONS", ()):
            return _merged_section_message(key, value, _dotted(prefix, loc[:-1]))
        return f"unknown config key {key!r}; valid keys of {owner.__name__}: {', '.join(sorted(owner.model_fields))}"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        return f"{key} must {_accepted_range(owner, loc[-1] if loc else None, ctx)}, got {_number(value)}"
    if kind in ("value_error", "assertion_error") and "error" in ctx:
        message = str(ctx["error"])
        if _model_at(cls, loc) is None and loc:  # a field's own check: the key, then what it accepts
            return f"{key}: {message}"
        path = _dotted(prefix, loc)  # a config's cross-field rule: its message, under its section's name
        return f"{path}: {message}" if path and not message.startswith(f"{path}.") else message
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        return f"{key}: expected a mapping for {ctx.get('class_name', 'a config section')}, got {value!r}"
    expected = _EXPECTED.get(kind.partition("_")[0])
    if expected is not None:
        return f"{key}: expected {expected}, got {value!r}"
    return f"{key}: {' '.join(first['msg'].split())}, got {value!r}"


def from_dict(cls: type[T], data: Mapping[str, Any], path: str = "") -> T:
    """Build the config ``cls`` from a nested mapping; missing keys take their defaults.

    Raises ConfigError for an unknown key (listing the valid ones), a value of the wrong type or one that
    the config rejects; ``path`` (default: the class's own ``SECTION``) is where ``cls`` sits in the run config.
    """
    prefix = path or getattr(cls, "SECTION", "")
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix or '<root>'}: expected a mapping for {cls.__name__}, got {data!r}")
    try:
        return cls.model_validate(dict(data))
    except ValidationError as err:
        raise ConfigError(error_message(err, cls, prefix)) from None


def to_dict(config: BaseModel) -> dict[str, Any]:
    """Plain nested dict of a config (enums as their values, tuples as lists): YAML/JSON ready."""
    return config.model_dump(mode="json")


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
