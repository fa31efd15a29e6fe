"""Every config validates one way: its ``__post_init__`` calls ``common.config_io.require`` (docs/INTERFACES.md).

Pure source and dataclass inspection: no Ray, no torch.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import textwrap
import typing
from pathlib import Path

import pytest

from actors.run_config import RunConfig
from common import config_io
from common.config_io import ConfigError, require

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("learner", "actors", "runstore")


def _config_classes() -> list[type]:
    """RunConfig and every config dataclass nested in it, down to the leaves."""
    seen: list[type] = []
    todo: list[type] = [RunConfig]
    while todo:
        cls = todo.pop()
        if cls in seen:
            continue
        seen.append(cls)
        hints = typing.get_type_hints(cls)
        todo += [hints[f.name] for f in dataclasses.fields(cls)
                 if dataclasses.is_dataclass(hints[f.name]) and isinstance(hints[f.name], type)]
    return seen


def _raises_and_require_calls(function: ast.AST) -> tuple[list[int], int]:
    """Line numbers of the ``raise`` statements in ``function`` and how many ``require(...)`` calls it makes."""
    raises = [node.lineno for node in ast.walk(function) if isinstance(node, ast.Raise)]
    calls = sum(1 for node in ast.walk(function) if isinstance(node, ast.Call)
                and isinstance(node.func, ast.Name) and node.func.id == "require")
    return raises, calls


def test_require_raises_config_error_with_the_message_as_given() -> None:
    assert require(True, "never shown") is None
    with pytest.raises(ConfigError) as err:
        require(False, "probe.window must be >= 1, got 0")
    assert str(err.value) == "probe.window must be >= 1, got 0"


def test_every_section_of_the_run_config_validates_through_require() -> None:
    classes = _config_classes()
    names = {cls.__name__ for cls in classes}
    assert {"RunConfig", "ModelConfig", "GroupingConfig", "LossConfig", "LearnerConfig", "MappoConfig", "QmixConfig",
            "RolloutConfig", "ProbeConfig", "ExplorationConfig", "RunLimits", "ClusterConfig",
            "RunStoreConfig"} <= names
    for cls in classes:
        if "__post_init__" not in vars(cls):
            continue  # a pure composition (BaselineConfig): its parts validate themselves
        post_init = cls.__post_init__
        tree = ast.parse(textwrap.dedent(inspect.getsource(post_init)))
        raises, calls = _raises_and_require_calls(tree)
        assert raises == [] and calls >= 1, f"{cls.__qualname__}.__post_init__ must validate through require()"
        assert post_init.__globals__["require"] is config_io.require, cls


def test_no_other_validation_helper_or_hand_raised_config_check() -> None:
    """No second copy of the helper, and no config class (by name) outside the run config's tree raising by hand."""
    helpers, hand_raised = [], []
    for package in PACKAGES:
        for source in sorted((ROOT / package).rglob("*.py")):
            where = str(source.relative_to(ROOT))
            for node in ast.walk(ast.parse(source.read_text(), where)):
                if isinstance(node, ast.FunctionDef) and node.name in ("require", "_require") \
                        and where != "common/config_io.py":
                    helpers.append(f"{where}:{node.lineno}")
                if isinstance(node, ast.ClassDef) and node.name.endswith("Config"):
                    for item in node.body:
                        if isinstance(item, ast.FunctionDef) and item.name == "__post_init__":
                            raises, _ = _raises_and_require_calls(item)
                            hand_raised += [f"{where}:{line} ({node.name})" for line in raises]
    assert helpers == []
    assert hand_raised == []
