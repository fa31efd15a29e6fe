"""A sweep of ``sosmarl sweep``: its YAML file, its search space and the run config of each trial.

A sweep file names the scenario, the base run config (a file, inline settings, or the scenario's recipe),
fixed ``--set``-style overrides, the search space over dotted run-config keys (the keys ``sosmarl train
--set`` takes), the number of trials, the trial budget in env steps, the evaluation metric and the ASHA
early stopping (docs/OPERATIONS.md, "Sweeps"):

    scenario: arena-1b2a-10
    base: ../arena-1b2a-10.yaml        # relative to this file; or a mapping of run-config settings
    set: [rollout.envs_per_worker=16]
    space:
      learner.lr: {loguniform: [1.0e-4, 3.0e-3]}
      loss.entropy_coef: {uniform: [0.0, 0.05]}
      grouping.mode: {choice: [single, random]}
      seed: {grid: [1, 2, 3]}          # every sampled config on three training seeds: ranked by their mean too
    trials: 8
    budget_steps: 100000
    metric: success_rate               # of the periodic greedy evaluations (eval.jsonl)
    asha: {grace_steps: 25000, reduction_factor: 2}

Everything is checked here, before Ray starts (``check_sweep``): a bad sweep is one :class:`SweepError`
line, exit status 2. The trial's run config is built by :func:`trial_config`, from the same loader as
``sosmarl train`` (``common.config_io``), so a value the search samples is checked as a typed one would be.
This module imports neither Ray nor torch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from actors.run_config import RunConfig, load_run_config, run_config_dict
from common.input_error import InputError
from env_server.scenarios import apply_overrides as scenario_overrides
from env_server.scenarios import get_scenario
from common.config_io import apply_overrides, from_dict, read_mapping

METRICS: dict[str, str] = {"success_rate": "max", "reach_rate": "max", "mean_return": "max", "mean_length": "min"}
"""The numbers of an evaluation record (``eval.jsonl``) a sweep can rank by, each with its default mode."""

MANAGED_KEYS = ("scenario", "limits.env_steps", "limits.minutes", "cluster.address", "cluster.metrics_port")
"""Run-config keys the sweep sets itself (the scenario, the budget, the cluster), never searched over."""

SEED_KEY = "seed"
"""The run config's training seed: a sweep dimension over it repeats configs on several seeds."""

SWEEP_KEYS = ("scenario", "base", "set", "space", "trials", "budget_steps", "metric", "mode", "asha", "seed")


class SweepError(InputError):
    """A mistake in a sweep file or in ``sosmarl sweep``'s flags; one line, exit status 2."""


@dataclass(frozen=True)
class Choice:
    """One of the listed values, each equally likely (``tune.choice``)."""

    values: tuple[Any, ...]

    def candidates(self) -> tuple[Any, ...]:
        """The values a trial may get, each checked against the run config before the sweep starts."""
        return self.values

    def as_data(self) -> dict[str, Any]:
        return {"choice": _plain(self.values)}


@dataclass(frozen=True)
class Uniform:
    """A float between ``low`` and ``high``: uniform (``tune.uniform``) or uniform in log (``tune.loguniform``)."""

    low: float
    high: float
    log: bool = False

    def candidates(self) -> tuple[float, ...]:
        """Both ends and the middle: a float key takes all of a range when it takes these."""
        middle = math.sqrt(self.low * self.high) if self.log else (self.low + self.high) / 2
        return self.low, middle, self.high

    def as_data(self) -> dict[str, Any]:
        return {"loguniform" if self.log else "uniform": [self.low, self.high]}


@dataclass(frozen=True)
class Grid:
    """Every listed value (``tune.grid_search``): each sample of the other dimensions is trained at every value,
    so ``trials`` x (the product of the grids' sizes) trials in all. A grid over ``seed`` repeats each sampled
    config on several training seeds; the results then also rank the configs by their mean over the seeds
    (``actors.sweep_results.config_rows``)."""

    values: tuple[Any, ...]

    def candidates(self) -> tuple[Any, ...]:
        return self.values

    def as_data(self) -> dict[str, Any]:
        return {"grid": _plain(self.values)}


Dimension = Choice | Uniform | Grid


@dataclass(frozen=True)
class Asha:
    """ASHA early stopping (``ray.tune.schedulers.ASHAScheduler``) on the evaluation metric, against env steps.

    A trial reaches a rung at ``grace_steps * reduction_factor**k`` env steps (below the budget) with the
    evaluation it reports there; it goes on only if its metric is in the best ``1 / reduction_factor`` of
    what every trial reported at that rung so far.
    """

    grace_steps: int
    reduction_factor: float = 2.0


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file (module docstring); ``base`` is already a mapping (a base file is read in)."""

    scenario: str
    space: tuple[tuple[str, Dimension], ...]
    budget_steps: int
    trials: int = 4
    base: Mapping[str, Any] = field(default_factory=dict)
    settings: tuple[str, ...] = ()
    metric: str = "success_rate"
    mode: str = "max"
    asha: Asha | None = None
    seed: int = 0

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(key for key, _ in self.space)

    @property
    def total_trials(self) -> int:
        """The trials the sweep trains: ``trials`` samples, each at every point of the grid dimensions."""
        total = self.trials
        for _, dim in self.space:
            if isinstance(dim, Grid):
                total *= len(dim.values)
        return total

    @property
    def seeded(self) -> bool:
        """Whether the space repeats configs over training seeds (a ``seed`` dimension)."""
        return SEED_KEY in self.keys

    def as_data(self) -> dict[str, Any]:
        """A self-contained sweep file of this spec (the base inline): what ``--resume`` reads back."""
        return {
            "scenario": self.scenario, "base": _plain(self.base), "set": list(self.settings),
            "space": {key: dim.as_data() for key, dim in self.space}, "trials": self.trials,
            "budget_steps": self.budget_steps, "metric": self.metric, "mode": self.mode,
            "asha": None if self.asha is None else {"grace_steps": self.asha.grace_steps,
                                                    "reduction_factor": self.asha.reduction_factor},
            "seed": self.seed,
        }


def _plain(node: Any) -> Any:
    if isinstance(node, Mapping):
        return {str(k): _plain(v) for k, v in node.items()}
    if isinstance(node, (list, tuple)):
        return [_plain(v) for v in node]
    return node


Recipe = Callable[[str], Path | None]
"""The run-config file of a scenario when the sweep names no base (``sosmarl train``'s ``scenario_config``)."""


def load_sweep(path: Path, recipe: Recipe = lambda _: None) -> SweepSpec:
    """Read and check a sweep file (raises SweepError or a config's ConfigError, one line each)."""
    data = read_mapping(path, "sweep file")
    spec = parse_sweep(data, path.parent, recipe)
    check_sweep(spec)
    return spec


def parse_sweep(data: Mapping[str, Any], folder: Path, recipe: Recipe = lambda _: None) -> SweepSpec:
    """The spec of a sweep file's mapping; a base file is read relative to ``folder`` (the sweep file's), and
    without a base the scenario's ``recipe`` is (none: the run-config defaults)."""
    unknown = [k for k in data if k not in SWEEP_KEYS]
    if unknown:
        raise SweepError(f"unknown sweep key {unknown[0]!r}; valid keys: {', '.join(SWEEP_KEYS)}")
    scenario = data.get("scenario")
    if not isinstance(scenario, str) or not scenario:
        raise SweepError("the sweep needs a scenario: a registry name (`sosmarl scenarios` lists them)")
    metric = data.get("metric", "success_rate")
    if metric not in METRICS:
        raise SweepError(f"metric {metric!r} is not a number of an evaluation; valid: {', '.join(METRICS)}")
    mode = data.get("mode", METRICS[metric])
    if mode not in ("max", "min"):
        raise SweepError(f"mode must be max or min, got {mode!r}")
    budget = _count(data.get("budget_steps"), "budget_steps", "the env steps each trial trains for")
    settings = data.get("set", [])
    if not isinstance(settings, list) or not all(isinstance(s, str) for s in settings):
        raise SweepError("set must be a list of KEY=VALUE strings, as `sosmarl train --set` takes them")
    return SweepSpec(
        scenario=scenario, space=_space(data.get("space")), budget_steps=budget,
        trials=_count(data.get("trials", 4), "trials", "how many trials the search samples"),
        base=_base(data.get("base"), folder, recipe(scenario)), settings=tuple(settings), metric=metric, mode=mode,
        asha=_asha(data.get("asha", {}), budget), seed=_count(data.get("seed", 0), "seed", "the search's seed", 0),
    )


def _count(value: Any, name: str, what: str, least: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise SweepError(f"{name} must be an integer >= {least} ({what}), got {value!r}")
    return value


def _base(value: Any, folder: Path, recipe: Path | None) -> Mapping[str, Any]:
    """The base run config as data: a file (relative to the sweep file), inline settings, or the recipe."""
    if isinstance(value, Mapping):
        return value
    if value is None:  # as `sosmarl train --scenario` does: the scenario's recipe when the project ships one
        return {} if recipe is None else read_mapping(recipe, "the base run config")
    if isinstance(value, str) and value:
        path = Path(value)
        return read_mapping(path if path.is_absolute() else folder / path, "the base run config")
    raise SweepError(f"base must be a run-config file or a mapping of run-config settings, got {value!r}")


def _space(value: Any) -> tuple[tuple[str, Dimension], ...]:
    if not isinstance(value, Mapping) or not value:
        raise SweepError("space must map at least one run-config key to {choice: [...]}, {grid: [...]}, "
                         "{uniform: [low, high]} or {loguniform: [low, high]}")
    return tuple((str(key), _dimension(str(key), spec)) for key, spec in value.items())


def _dimension(key: str, spec: Any) -> Dimension:
    if not isinstance(spec, Mapping) or len(spec) != 1:
        raise SweepError(f"space {key!r}: give one of choice, grid, uniform, loguniform, e.g. "
                         f"{{uniform: [0.0, 0.1]}}; got {spec!r}")
    (kind, args), = spec.items()
    if kind in ("choice", "grid"):
        if not isinstance(args, list) or not args:
            raise SweepError(f"space {key!r}: {kind} needs a non-empty list of values, got {args!r}")
        values = tuple(tuple(v) if isinstance(v, list) else v for v in args)
        if kind == "grid" and len(set(map(repr, values))) < len(values):
            raise SweepError(f"space {key!r}: grid lists a value twice: {args!r}")
        return Choice(values) if kind == "choice" else Grid(values)
    if kind in ("uniform", "loguniform"):
        if (not isinstance(args, list) or len(args) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in args)):
            raise SweepError(f"space {key!r}: {kind} needs [low, high], two numbers, got {args!r}")
        low, high = float(args[0]), float(args[1])
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise SweepError(f"space {key!r}: {kind} needs low < high, got [{args[0]}, {args[1]}]")
        if kind == "loguniform" and low <= 0:
            raise SweepError(f"space {key!r}: loguniform needs low > 0, got {args[0]}")
        return Uniform(low, high, log=kind == "loguniform")
    raise SweepError(f"space {key!r}: unknown kind {kind!r}; valid: choice, grid, uniform, loguniform")


def _asha(value: Any, budget: int) -> Asha | None:
    """ASHA's settings (``asha: off`` or ``asha: null``: none, every trial trains its whole budget)."""
    if value is None or value is False:
        return None
    if not isinstance(value, Mapping):
        raise SweepError(f"asha must be a mapping {{grace_steps: N, reduction_factor: F}} or off, got {value!r}")
    unknown = [k for k in value if k not in ("grace_steps", "reduction_factor")]
    if unknown:
        raise SweepError(f"unknown asha key {unknown[0]!r}; valid keys: grace_steps, reduction_factor")
    grace = _count(value.get("grace_steps", max(1, budget // 4)), "asha.grace_steps",
                   "the env steps every trial trains before ASHA may stop it")
    if grace >= budget:
        raise SweepError(f"asha.grace_steps ({grace}) must be below budget_steps ({budget}): ASHA would never stop "
                         "a trial")
    factor = value.get("reduction_factor", 2.0)
    if isinstance(factor, bool) or not isinstance(factor, (int, float)) or not factor > 1:
        raise SweepError(f"asha.reduction_factor must be a number > 1, got {factor!r}")
    return Asha(grace, float(factor))


def _set_key(data: dict[str, Any], key: str, value: Any) -> None:
    """Set the dotted ``key`` in the nested mapping ``data`` (sections are created as needed)."""
    *sections, last = key.split(".")
    node = data
    for depth, name in enumerate(sections):
        child = node.setdefault(name, {})
        if not isinstance(child, dict):
            raise SweepError(f"space {key!r}: {'.'.join(sections[: depth + 1])!r} is a value, not a section")
        node = child
    node[last] = value


def trial_config(spec: SweepSpec, params: Mapping[str, Any], address: str = "") -> RunConfig:
    """The run config of the trial with the sampled ``params`` (dotted key -> value): the base, the fixed
    overrides, the sample, then what the sweep sets itself (scenario, budget, cluster)."""
    data = apply_overrides(spec.base, spec.settings)
    for key, value in params.items():
        _set_key(data, key, list(value) if isinstance(value, tuple) else value)
    data = apply_overrides(data, [f"scenario={spec.scenario}", f"limits.env_steps={spec.budget_steps}",
                                  "limits.minutes=0", "cluster.metrics_port=0"])
    _set_key(data, "cluster.address", address)  # not through YAML: an address "host:port" is a string as given
    return from_dict(RunConfig, data)


def _default_value(key: str) -> Any:
    """The default of a dotted run-config key (None where it is no key: the loader then names the error)."""
    node: Any = run_config_dict(load_run_config(None))
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def check_sweep(spec: SweepSpec, address: str = "") -> RunConfig:
    """Every value a trial may get makes a valid run config, and the budget sees evaluations; the run config
    of a first trial (middle values) comes back. Raises SweepError / ConfigError (one line) otherwise."""
    for key, dim in spec.space:
        if key in MANAGED_KEYS:
            raise SweepError(f"space {key!r}: the sweep sets this key itself (scenario, budget_steps, --address)")
        default = _default_value(key)
        if isinstance(dim, Uniform) and isinstance(default, int) and not isinstance(default, bool):
            raise SweepError(f"space {key!r}: an int key; give it a choice of values instead of a range")
        if isinstance(default, dict):
            raise SweepError(f"space {key!r}: a section, not a key; name one of its keys ({key}.{next(iter(default))})")
    first = {key: dim.candidates()[len(dim.candidates()) // 2] for key, dim in spec.space}
    for key, dim in spec.space:
        for value in dim.candidates():
            try:
                trial_config(spec, {**first, key: value}, address)
            except InputError as err:
                raise SweepError(f"space {key!r} = {value!r}: {err}") from None
    config = trial_config(spec, first, address)
    scenario_overrides(get_scenario(config.scenario), config.scenario_set)  # a bad scenario fails here
    if config.placement.is_set or any(key.startswith("placement.") for key, _ in spec.space):
        raise SweepError("placement.*: a trial's actors share one placement-group bundle, so one node "
                         "(actors.sweep_trial.trial_bundles); leave the placement to Ray in a sweep")
    per_update = config.rollout.env_steps_per_batch
    if spec.asha is not None and spec.seeded:
        raise SweepError("asha with a seed dimension would stop a config's unlucky seeds, not its worse configs; "
                         "set asha: off (the configs are ranked by their mean over the seeds)")
    if spec.asha is not None:
        if not config.limits.eval_every:
            raise SweepError("ASHA stops on the periodic evaluations, but limits.eval_every is 0 in the trial config; "
                             "set limits.eval_every >= 1 (or asha: off)")
        first_eval = config.limits.eval_every * per_update
        if first_eval >= spec.budget_steps:
            raise SweepError(f"budget_steps ({spec.budget_steps}) ends before a trial's first periodic evaluation "
                             f"(every {config.limits.eval_every} updates of {per_update} env steps = {first_eval}); "
                             "raise budget_steps or lower limits.eval_every")
    if spec.budget_steps < per_update:
        raise SweepError(f"budget_steps ({spec.budget_steps}) is less than one update ({per_update} env steps: "
                         "rollout.envs_per_worker x rollout.length)")
    return config
