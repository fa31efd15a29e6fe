"""The base of every config section: a frozen pydantic model that refuses unknown keys.

A section declares its fields with a docstring under each (pydantic keeps it as the field's description)
and simple bounds as ``Field(ge=..., gt=..., le=..., lt=...)``; a cross-field rule is a
``model_validator(mode="after")`` that calls ``common.config_io.require``. Built by keywords or through the
loader (``common.config_io.from_dict`` / ``load_yaml``), a bad value raises ``ConfigError`` on one line naming
the full dotted key (``SECTION``: where the section sits in the run config). On top of pydantic's lax mode,
enums are accepted by value or by name, a bool also as ``true/false/yes/no/on/off/1/0`` (and only so), and a
bool is no number.
"""

from __future__ import annotations

import enum
import types
import typing
from typing import Any, ClassVar, Self

from pydantic import BaseModel, ConfigDict, ValidationError, ValidationInfo, field_validator
from pydantic._internal._model_construction import ModelMetaclass

from common.config_io import ConfigError, error_message

_TRUE_STRINGS = frozenset({"true", "yes", "on", "1"})
_FALSE_STRINGS = frozenset({"false", "no", "off", "0"})


def _accepted(value: Any, hint: Any) -> Any:
    """``value`` as the field type ``hint`` takes it (pydantic then validates); ConfigError where it is refused."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        if value is None:
            return None
        hint = next((a for a in typing.get_args(hint) if a is not type(None)), hint)
    if hint is bool:
        if isinstance(value, str) and value.strip().lower() in _TRUE_STRINGS | _FALSE_STRINGS:
            return value.strip().lower() in _TRUE_STRINGS
        if not isinstance(value, bool):
            raise ConfigError(f"expected a bool (true/false), got {value!r}")
    elif hint in (int, float) and isinstance(value, bool):
        raise ConfigError(f"expected {'an int' if hint is int else 'a float'}, got {value!r}")
    elif isinstance(hint, type) and issubclass(hint, enum.Enum) and not isinstance(value, hint):
        for member in hint:
            if value == member.value or (isinstance(value, str) and value == member.name):
                return member
        valid = ", ".join(repr(m.value) for m in hint)
        raise ConfigError(f"{value!r} is not a valid {hint.__name__}; valid: {valid}")
    elif typing.get_origin(hint) is tuple and isinstance(value, (list, tuple)):
        args = typing.get_args(hint)
        if args and args[-1] is not Ellipsis and len(value) != len(args):
            raise ConfigError(f"expected a list of {len(args)} items, got {len(value)}")
    return value


class _ConfigMeta(ModelMetaclass):
    """Building a section by keywords (``ProbeConfig(window=0)``) raises ConfigError, as the loader does.

    On the metaclass, not in ``__init__``: pydantic validates a nested section without calling its class,
    so the error of a nested value reaches the outermost call whole, with its dotted location.
    """

    def __call__(cls, *args: Any, **kwargs: Any) -> Any:
        try:
            return super().__call__(*args, **kwargs)
        except ValidationError as err:
            raise ConfigError(error_message(err, cls, getattr(cls, "SECTION", ""))) from None


class ConfigModel(BaseModel, metaclass=_ConfigMeta):
    """A config section: frozen, strict about its keys, each field described by the docstring under it."""

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)

    SECTION: ClassVar[str] = ""
    """The dotted key of this section in the run config (``probe``, ``baselines.qmix``): the errors of a
    section built on its own name their keys under it."""
    MERGED_SECTIONS: ClassVar[tuple[str, ...]] = ()
    """Former sub-sections whose keys are now keys of this section (the loader names the new key)."""

    @field_validator("*", mode="before")
    @classmethod
    def _accept(cls, value: Any, info: ValidationInfo) -> Any:
        return _accepted(value, cls.model_fields[info.field_name].annotation)

    def replace(self, **changes: Any) -> Self:
        """A copy with ``changes``, validated again (``model_copy(update=...)`` would not validate)."""
        return type(self)(**{**{name: getattr(self, name) for name in type(self).model_fields}, **changes})
