"""Every config validates one way (docs/INTERFACES.md): a frozen pydantic model (``common.config_model``) that
refuses unknown keys, its bounds as ``Field`` constraints, its cross-field rules in ``model_validator`` methods
that call ``common.config_io.require``.

Pure source and model inspection: no Ray, no torch.
"""

from __future__ import annotations

import ast
import inspect
import textwrap
from pathlib import Path

import pytest
from pydantic import BaseModel

from actors.run_config import RunConfig
from common import config_io
from common.config_io import ConfigError, require
from common.config_model import ConfigModel

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("learner", "actors", "runstore")


def _config_classes() -> list[type[ConfigModel]]:
    """RunConfig and every config model nested in it, down to the leaves."""
    seen: list[type] = []
    todo: list[type] = [RunConfig]
    while todo:
        cls = todo.pop()
        if cls in seen:
            continue
        seen.append(cls)
        todo += [f.annotation for f in cls.model_fields.values()
                 if isinstance(f.annotation, type) and issubclass(f.annotation, BaseModel)]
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


def test_every_section_of_the_run_config_is_a_frozen_strict_described_model() -> None:
    classes = _config_classes()
    names = {cls.__name__ for cls in classes}
    assert {"RunConfig", "ModelConfig", "GroupingConfig", "LossConfig", "LearnerConfig", "MappoConfig", "QmixConfig",
            "RolloutConfig", "ProbeConfig", "ExplorationConfig", "RunLimits", "ClusterConfig",
            "RunStoreConfig", "BaselineConfig"} <= names
    for cls in classes:
        assert issubclass(cls, ConfigModel), cls
        assert cls.model_config["frozen"] and cls.model_config["extra"] == "forbid", cls
        assert "__post_init__" not in vars(cls), cls
        undescribed = [name for name, f in cls.model_fields.items() if not f.description]
        assert undescribed == [], f"{cls.__name__}: fields without a docstring: {undescribed}"
        assert cls is RunConfig or cls.SECTION, f"{cls.__name__} names no SECTION for its errors"


def test_cross_field_rules_validate_through_require() -> None:
    for cls in _config_classes():
        for decorator in cls.__pydantic_decorators__.model_validators.values():
            function = decorator.func
            tree = ast.parse(textwrap.dedent(inspect.getsource(function)))
            raises, calls = _raises_and_require_calls(tree)
            assert raises == [] and calls >= 1, f"{cls.__qualname__}.{function.__name__} must validate through require()"
            assert function.__globals__["require"] is config_io.require, cls


def test_no_other_validation_helper_or_hand_raised_config_check() -> None:
    """No second copy of the helper, and no config class (by name) raising by hand in a validator or a
    ``__post_init__``."""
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
                        validator = any(isinstance(d, ast.Call) and getattr(d.func, "id", "") == "model_validator"
                                        for d in getattr(item, "decorator_list", ()))
                        if isinstance(item, ast.FunctionDef) and (item.name == "__post_init__" or validator):
                            raises, _ = _raises_and_require_calls(item)
                            hand_raised += [f"{where}:{line} ({node.name})" for line in raises]
    assert helpers == []
    assert hand_raised == []


@pytest.mark.parametrize(("settings", "message"), [
    ({"learner": {"sequence_length": 8}}, "learner.sequence_length needs model.recurrent=true"),
    ({"model": {"recurrent": True}, "learner": {"sequence_length": 5}},
     r"learner.sequence_length \(5\) must divide rollout.length \(32\)"),
    ({"model": {"recurrent": True}, "learner": {"sequence_length": 32, "minibatches": 8},
      "rollout": {"envs_per_worker": 4}}, r"learner.minibatches \(8\) must not exceed the 4 windows"),
    ({"algorithm": "mappo", "grouping": {"mode": "none"}, "probe": {"num_workers": 0}, "model": {"recurrent": True},
      "learner": {"sequence_length": 8}}, "learner.sequence_length is SOS-MARL's learner's"),
    ({"algorithm": "ippo", "grouping": {"mode": "none"}, "probe": {"num_workers": 0},
      "baselines": {"mappo": {"chunk_length": 8}}}, "baselines.mappo.chunk_length needs model.recurrent=true"),
    ({"algorithm": "mappo", "grouping": {"mode": "none"}, "probe": {"num_workers": 0}, "model": {"recurrent": True},
      "baselines": {"mappo": {"chunk_length": 10}}}, r"baselines.mappo.chunk_length \(10\) must divide"),
    ({"grouping": {"mode": "single", "train_random_share": 0.2}},
     r"grouping.train_random_share .* needs grouping.mode=auto \(got single\)"),
    ({"grouping": {"mode": "distance", "min_group_lifetime": 4}},
     r"grouping.min_group_lifetime .* needs grouping.mode=auto \(got distance\)"),
])
def test_sequence_training_settings_are_checked_early(settings: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        config_io.from_dict(RunConfig, settings)
