"""The PettingZoo and Gymnasium wrappers, and ``make_env``."""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

from env_server import make_env
from env_server.constants import Mode
from env_server.errors import BoxPushError
from env_server.gym_env import ENV_ID, BoxPushGymEnv, register_envs
from env_server.pz_env import BoxPushParallelEnv
from tests.env_server.tiny_maps import TINY

ROOT = Path(__file__).resolve().parents[2]

# Agents far from the only box: a random policy cannot finish in a few steps.
SMALL = """
##########
#A.......#
#..BB....#
#..BB....#
#........#
#......GG#
#.A......#
##########
"""


def _api_test_without_warnings(env: BoxPushParallelEnv, num_cycles: int) -> None:
    # parallel_api_test reports some API breaches (a live agent given no reward, ...) only as warnings
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=num_cycles)
    assert [str(w.message) for w in caught] == []


def test_parallel_api_test_on_registry_scenario() -> None:
    env = make_env("close-2b4a-30", seed=0)
    assert env.max_steps == 300  # num_cycles below lets both test episodes reach truncation
    _api_test_without_warnings(env, num_cycles=400)


def test_parallel_api_test_on_small_ascii_map() -> None:
    _api_test_without_warnings(make_env(ascii_map=SMALL, max_steps=40), num_cycles=100)


def test_parallel_seed_test() -> None:
    parallel_seed_test(lambda: make_env("close-2b4a-30", seed=1, max_steps=30), num_cycles=30)


def test_observations_lie_in_their_spaces() -> None:
    env = make_env("close-4b8a-30", seed=2, max_steps=10)
    obs, infos = env.reset(seed=2)
    assert set(obs) == set(env.possible_agents) == set(infos)
    rng = np.random.default_rng(0)
    for _ in range(3):
        for agent, o in obs.items():
            space = env.observation_space(agent)
            assert space.contains(o), agent
            assert o["grid"].dtype == np.uint8 and o["grid"].shape == (9, 11, 11)
            assert o["box_mask"].dtype == np.int8 and o["box_mask"].shape == (3,)
        obs, *_ = env.step({a: int(rng.integers(0, 5)) for a in env.agents})


def test_team_reward_truncation_and_infos() -> None:
    env = make_env(ascii_map=SMALL, max_steps=5)
    _, infos = env.reset()
    assert infos == {"agent_0": {}, "agent_1": {}}  # the outcome keys are in step infos only
    for t in range(1, 6):
        obs, rewards, terms, truncs, infos = env.step({a: 0 for a in env.agents})
        assert set(obs) == set(rewards) == set(terms) == set(truncs) == set(infos) == {"agent_0", "agent_1"}
        assert len(set(rewards.values())) == 1
        assert all(info["steps"] == t for info in infos.values())
        assert not any(terms.values())
        assert all(truncs.values()) == (t == 5)
    assert env.agents == []
    with pytest.raises(BoxPushError, match="reset"):
        env.step({"agent_0": 0, "agent_1": 0})


def test_delivery_terminates_with_success() -> None:
    env = make_env(ascii_map=TINY, max_steps=10)
    env.reset()
    np.testing.assert_array_equal(env.agent_positions(), [[1, 6], [4, 2], [4, 3]])
    np.testing.assert_array_equal(env.box_positions(), [[2, 2]])
    assert env.agent_positions().shape == (3, 2) and env.boxes_delivered().tolist() == [False]
    _, rewards, terms, truncs, infos = env.step({"agent_0": 0, "agent_1": 1, "agent_2": 1})
    assert rewards == {a: pytest.approx(11.0) for a in env.possible_agents}  # potential 1 -> 0, delivered
    assert all(terms.values()) and not any(truncs.values())
    assert infos["agent_2"] == {"success": True, "reach_rate": 1.0, "steps": 1}
    assert env.agents == [] and env.boxes_delivered().tolist() == [True]
    np.testing.assert_array_equal(env.agent_positions(), [[1, 6], [3, 2], [3, 3]])


def test_the_outcome_survives_supersuits_info_merge() -> None:
    # SuperSuit's vector env (PettingZoo -> SuperSuit -> Stable-Baselines3) resets an ended episode at
    # once and merges the reset infos into the last step's: {**step_info, **reset_info} per agent.
    env = make_env(ascii_map=TINY, max_steps=10)
    env.reset()
    _, _, terms, _, step_infos = env.step({"agent_0": 0, "agent_1": 1, "agent_2": 1})
    assert all(terms.values())
    _, reset_infos = env.reset()
    merged = {a: {**step_infos[a], **reset_infos[a]} for a in env.possible_agents}
    assert all(info == {"success": True, "reach_rate": 1.0, "steps": 1} for info in merged.values())


def test_normal_mode_override() -> None:
    env = make_env(ascii_map=TINY, mode="normal", max_steps=10)
    env.reset()
    _, rewards, terms, *_ = env.step({"agent_0": 0, "agent_1": 1, "agent_2": 0})
    assert all(terms.values()) and rewards["agent_0"] == pytest.approx(11.0)


def test_state_is_flat_global_state() -> None:
    env = make_env("close-2b4a-30", seed=0)
    env.reset(seed=4)
    env.step({a: 2 for a in env.agents})
    state = env.state()
    n, m = 4, 2
    assert state.shape == env.state_space.shape == (3 * n + 4 * m,) and state.dtype == np.int32
    assert env.state_space.contains(state)
    np.testing.assert_array_equal(state[: 2 * n], env.agent_positions().reshape(-1))
    np.testing.assert_array_equal(state[2 * n : 3 * n], [2, 2, 2, 2])
    np.testing.assert_array_equal(state[3 * n : 3 * n + 2 * m], env.box_positions().reshape(-1))
    np.testing.assert_array_equal(state[3 * n + 2 * m : 3 * n + 3 * m], env.boxes_delivered())


def test_positions_are_copies() -> None:
    env = make_env(ascii_map=SMALL, max_steps=5)
    env.reset()
    pos = env.agent_positions()
    pos[:] = 0
    assert env.agent_positions()[0].tolist() == [1, 1]


def test_reset_seed_fixes_placements() -> None:
    env = make_env("close-2b4a-30", seed=0)
    env.reset(seed=7)
    first = (env.agent_positions(), env.box_positions())
    env.reset(seed=8)
    other = env.agent_positions()
    env.reset(seed=7)
    np.testing.assert_array_equal(env.agent_positions(), first[0])
    np.testing.assert_array_equal(env.box_positions(), first[1])
    assert not np.array_equal(other, first[0])
    again = make_env("close-2b4a-30", seed=0)
    again.reset(seed=7)
    np.testing.assert_array_equal(again.agent_positions(), first[0])


def test_map_seed_changes_the_map() -> None:
    a = make_env("close-2b4a-30", seed=0).layout
    b = make_env("close-2b4a-30", seed=1).layout
    assert not np.array_equal(a.walls, b.walls)


@pytest.mark.parametrize(
    ("actions", "message"),
    [
        ({"agent_0": 0}, "missing"),
        ({"agent_0": 0, "agent_1": 0, "agent_9": 0}, "unknown"),
        ({"agent_0": 0, "agent_1": 5}, "out of range"),
        ({"agent_0": -1, "agent_1": 0}, "out of range"),
        ({"agent_0": 1.5, "agent_1": 0}, "integer"),
        ({"agent_0": np.array([1, 2]), "agent_1": np.array([0, 0])}, "single integer"),
        ([0, 0], "dict"),
    ],
)
def test_bad_actions(actions: object, message: str) -> None:
    env = make_env(ascii_map=SMALL, max_steps=5)
    env.reset()
    with pytest.raises(BoxPushError, match=message):
        env.step(actions)  # type: ignore[arg-type]


def test_step_before_reset_and_unknown_agent_space() -> None:
    env = make_env(ascii_map=SMALL, max_steps=5)
    with pytest.raises(BoxPushError, match="reset"):
        env.step({"agent_0": 0, "agent_1": 0})
    with pytest.raises(BoxPushError, match="unknown agent"):
        env.action_space("agent_7")


def test_render_modes() -> None:
    env = make_env(ascii_map=SMALL, max_steps=5, render_mode="rgb_array")
    env.reset()
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    groups = (np.array([0, 0]), np.array([0, 1]), np.array([0.2, 0.8]))
    assert not np.array_equal(env.render(groups), frame)
    silent = make_env(ascii_map=SMALL, max_steps=5)
    silent.reset()
    with pytest.raises(BoxPushError, match="render_mode"):
        silent.render()
    with pytest.raises(BoxPushError, match="render_mode"):
        make_env(ascii_map=SMALL, render_mode="human")


def test_make_env_overrides() -> None:
    env = make_env("close-2b4a-30", seed=0, max_steps=7, n_agents=6)
    assert env.max_steps == 7 and len(env.possible_agents) == 6
    assert make_env("normal-2b4a-30", seed=0).core.mode is Mode.NORMAL
    assert make_env("normal-2b4a-30", seed=0, mode="close").core.mode is Mode.CLOSE
    assert isinstance(make_env(ascii_map=SMALL), BoxPushParallelEnv)


def test_make_env_reads_map_files(tmp_path: Path) -> None:
    path = tmp_path / "small.txt"
    path.write_text(SMALL)
    env = make_env(ascii_map=path, max_steps=3)
    env.reset()
    np.testing.assert_array_equal(env.agent_positions(), [[1, 1], [6, 2]])


@pytest.mark.parametrize(
    ("args", "kwargs", "message"),
    [
        (("close-2b4a-31",), {}, "unknown scenario"),
        ((), {}, "exactly one"),
        (("close-2b4a-30",), {"ascii_map": SMALL}, "exactly one"),
        (("close-2b4a-30",), {"no_such_field": 3}, "unknown scenario setting"),
        (("close-2b4a-30",), {"mode": "loose"}, "mode"),
        (("close-2b4a-30",), {"n_boxes": 10_000}, "more boxes than fit"),
        (("close-2b4a-30",), {"seed": -1}, "seed"),
        (("close-2b4a-30",), {"obs_boxes": 0}, "obs_boxes"),
        ((), {"ascii_map": "#####\n#AX.#\n#####\n"}, "unknown character"),
        ((), {"ascii_map": "/no/such/map.txt"}, "cannot read"),
    ],
)
def test_make_env_errors(args: tuple, kwargs: dict, message: str) -> None:
    with pytest.raises(BoxPushError, match=message):
        make_env(*args, **kwargs)


def test_gym_env_registration_and_step() -> None:
    register_envs()  # importing env_server registered it already: a second call is harmless
    env = gymnasium.make(ENV_ID, scenario="close-2b4a-30", seed=0)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert obs["grid"].shape == (4, 9, 11, 11) and obs["box_mask"].shape == (4, 3)
    assert info == {}  # outcome keys only in step infos, as in the PettingZoo env
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert isinstance(reward, float) and info["steps"] == 1 and not terminated and not truncated
    with pytest.raises(BoxPushError, match="shape"):
        env.step(np.zeros(3, dtype=np.int64))
    with pytest.raises(BoxPushError, match="out of range"):
        env.step(np.array([0, 0, 7, 0]))
    env.close()


def test_gym_env_passes_gymnasium_checker() -> None:
    env = gymnasium.make(ENV_ID, ascii_map=SMALL, max_steps=20, render_mode="rgb_array")
    assert isinstance(env.unwrapped, BoxPushGymEnv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=False)
    assert [str(w.message) for w in caught] == []


@pytest.mark.slow  # starts a process (the fast lane starts none)
def test_importing_env_server_is_cheap() -> None:
    # Registering BoxPush-v0 imports Gymnasium's registry (its one side effect), nothing of the env itself.
    code = (
        "import sys, env_server, env_server.constants, gymnasium\n"
        "heavy = [m for m in ('pettingzoo', 'PIL', 'numba', 'env_server.core', 'env_server.gym_env')"
        " if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        f"assert {ENV_ID!r} in gymnasium.registry\n"
        "assert callable(env_server.make_env) and 'pettingzoo' in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, timeout=60)


@pytest.mark.slow  # starts a process (the fast lane starts none)
@pytest.mark.parametrize("make_id", [ENV_ID, f"env_server:{ENV_ID}"])
def test_gymnasium_make_after_importing_the_package(make_id: str) -> None:
    # A fresh interpreter: this process's registry has the id already. "env_server:BoxPush-v0" makes
    # gymnasium import the package itself; the plain id needs ``import env_server`` first, as with ale_py.
    prelude = "" if ":" in make_id else "import env_server\n"
    code = (
        "import warnings; warnings.simplefilter('error')\n"
        f"{prelude}import gymnasium\n"
        f"env = gymnasium.make({make_id!r}, scenario='close-2b4a-30', seed=0)\n"
        "obs, info = env.reset(seed=1)\n"
        "assert type(env.unwrapped).__name__ == 'BoxPushGymEnv' and info == {}\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, timeout=120)
