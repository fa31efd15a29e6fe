"""The strict config loader and the model-side configs."""

from __future__ import annotations

from pathlib import Path

import pytest

from learner.config import (
    ConfigError,
    ConfigModel,
    GroupingConfig,
    GroupingMode,
    LossConfig,
    ModelConfig,
    ReturnTarget,
    StatePooling,
    apply_overrides,
    from_dict,
    load_yaml,
    parse_override,
    to_dict,
    with_overrides,
)


class ComposedConfig(ConfigModel):
    """A trainer-like config composing the model-side ones (as a later TrainConfig will)."""

    model: ModelConfig = ModelConfig()
    """Networks."""
    grouping: GroupingConfig = GroupingConfig()
    """Grouping."""
    loss: LossConfig = LossConfig()
    """Losses."""
    name: str = "run"
    """Run name."""
    seed: int | None = None
    """Optional seed."""


def test_defaults_are_valid_and_derived_values_are_properties() -> None:
    model = ModelConfig()
    assert model.obs_channels == 3 + 2 * model.obs_boxes
    assert model.num_actions == 5
    assert GroupingConfig().mode is GroupingMode.AUTO
    assert LossConfig().target is ReturnTarget.LAMBDA


def test_nested_dict_with_coercion() -> None:
    cfg = from_dict(
        ComposedConfig,
        {
            "model": {"embed_dim": "32", "env_cnn_channels": [8, 16], "state_pooling": "attention"},
            "grouping": {"mode": "SINGLE", "tau": 1, "max_group_size": 3.0},
            "loss": {"normalise_advantages": "false", "target": "nstep"},
            "seed": 7,
        },
    )
    assert cfg.model.embed_dim == 32
    assert cfg.model.env_cnn_channels == (8, 16)
    assert cfg.model.state_pooling is StatePooling.ATTENTION
    assert cfg.grouping.mode is GroupingMode.SINGLE  # by enum name
    assert cfg.grouping.tau == 1.0 and isinstance(cfg.grouping.tau, float)
    assert cfg.grouping.max_group_size == 3
    assert cfg.loss.normalise_advantages is False
    assert cfg.loss.target is ReturnTarget.NSTEP
    assert cfg.seed == 7


def test_unknown_key_names_the_key_and_lists_valid_ones() -> None:
    with pytest.raises(ConfigError) as err:
        from_dict(ComposedConfig, {"grouping": {"tua": 0.3}})
    message = str(err.value)
    assert "'grouping.tua'" in message
    assert "tau" in message and "max_group_size" in message


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        ({"model": {"embed_dim": "wide"}}, "model.embed_dim: expected an int"),
        ({"model": {"embed_dim": True}}, "model.embed_dim: expected an int"),
        ({"grouping": {"mode": "clusters"}}, "valid: 'auto', 'single', 'random', 'none'"),
        ({"loss": {"normalise_advantages": "maybe"}}, "expected a bool"),
        ({"model": {"env_cnn_channels": [8]}}, "expected a list of 2 items"),
        ({"model": {"env_cnn_channels": 8}}, "expected a list"),
        ({"name": 3}, "name: expected a string"),
        ({"model": 3}, "expected a mapping for ModelConfig"),
    ],
)
def test_wrong_types_raise_config_error(data: dict, fragment: str) -> None:
    with pytest.raises(ConfigError, match=None) as err:
        from_dict(ComposedConfig, data)
    assert fragment in str(err.value)


@pytest.mark.parametrize(
    ("cls", "data", "fragment"),
    [
        (ModelConfig, {"embed_dim": 30, "num_heads": 4}, "divisible by num_heads"),
        (ModelConfig, {"decoder_layers": 0}, "decoder_layers must be >= 1"),
        (GroupingConfig, {"tau": 1.5}, "tau must lie in [0, 1]"),
        (GroupingConfig, {"max_group_size": 0}, "max_group_size must be >= 1"),
        (LossConfig, {"clip_eps": 0.0}, "clip_eps must lie in (0, 1)"),
        (LossConfig, {"n_step": 0}, "n_step must be >= 1"),
    ],
)
def test_validation_hook_messages(cls: type, data: dict, fragment: str) -> None:
    with pytest.raises(ConfigError) as err:
        from_dict(cls, data)
    assert fragment in str(err.value)


def test_nested_validation_error_names_the_section() -> None:
    with pytest.raises(ConfigError) as err:
        from_dict(ComposedConfig, {"grouping": {"tau": -1}})
    assert str(err.value) == "grouping.tau must lie in [0, 1], got -1"  # the full dotted key, what is accepted
    with pytest.raises(ConfigError) as err:
        from_dict(ComposedConfig, {"model": {"embed_dim": 30, "num_heads": 4}})
    assert str(err.value).startswith("model: embed_dim (30) must be divisible")  # a cross-field rule: its section


def test_config_error_is_a_value_error() -> None:
    assert issubclass(ConfigError, ValueError)


def test_overrides_parse_yaml_values_and_nest() -> None:
    assert parse_override("grouping.tau=0.25") == (["grouping", "tau"], 0.25)
    assert parse_override("name=abc") == (["name"], "abc")
    data = apply_overrides({"grouping": {"tau": 0.1}}, ["grouping.tau=0.3", "model.env_cnn_channels=[4, 8]"])
    assert data == {"grouping": {"tau": 0.3}, "model": {"env_cnn_channels": [4, 8]}}
    cfg = from_dict(ComposedConfig, data)
    assert cfg.grouping.tau == 0.3 and cfg.model.env_cnn_channels == (4, 8)


@pytest.mark.parametrize("text", ["grouping.tau", "=3", "a..b=1", "grouping.tau=[1,"])
def test_malformed_override(text: str) -> None:
    with pytest.raises(ConfigError):
        parse_override(text)


def test_override_into_a_value_is_an_error() -> None:
    with pytest.raises(ConfigError, match="is a value, not a section"):
        apply_overrides({"name": "x"}, ["name.sub=1"])


def test_load_yaml_with_overrides(tmp_path: Path) -> None:
    path = tmp_path / "cfg.yaml"
    path.write_text("grouping:\n  mode: random\n  tau: 0.4\nloss:\n  gamma: 0.95\n")
    cfg = load_yaml(ComposedConfig, path, ["grouping.tau=0.6", "loss.td_lambda=1e-1"])
    assert cfg.grouping.mode is GroupingMode.RANDOM
    assert cfg.grouping.tau == 0.6
    assert cfg.loss.gamma == 0.95
    assert cfg.loss.td_lambda == pytest.approx(0.1)  # YAML 1.1 reads 1e-1 as a string; coerced
    assert load_yaml(ComposedConfig) == ComposedConfig()


def test_load_yaml_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read config file"):
        load_yaml(ComposedConfig, tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("grouping: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_yaml(ComposedConfig, bad)
    scalar = tmp_path / "scalar.yaml"
    scalar.write_text("3\n")
    with pytest.raises(ConfigError, match="mapping at the top level"):
        load_yaml(ComposedConfig, scalar)
    typo = tmp_path / "typo.yaml"
    typo.write_text("modle:\n  embed_dim: 8\n")
    with pytest.raises(ConfigError, match="'modle'"):
        load_yaml(ComposedConfig, typo)


def test_to_dict_round_trip_and_with_overrides() -> None:
    cfg = ComposedConfig(grouping=GroupingConfig(mode=GroupingMode.NONE), seed=3)
    plain = to_dict(cfg)
    assert plain["grouping"]["mode"] == "none"
    assert plain["model"]["env_cnn_channels"] == [16, 32]
    assert from_dict(ComposedConfig, plain) == cfg
    changed = with_overrides(cfg, ["grouping.mode=auto", "seed=null"])
    assert changed.grouping.mode is GroupingMode.AUTO and changed.seed is None
    with pytest.raises(ConfigError):
        with_overrides(cfg, ["grouping.max_group_size=-1"])
