"""PettingZoo's own API test passes against an environment hosted by the env service."""

from __future__ import annotations

import warnings

import numpy as np
from pettingzoo.test import parallel_api_test

from env_server.client import remote_parallel_env
from env_server.factory import make_env
from env_server.remote_types import EnvSpec
from tests.wire.wire_helpers import SMALL_MAP


def test_parallel_api_test_against_a_remote_env(target: str) -> None:
    env = remote_parallel_env(target, EnvSpec(scenario="close-2b4a-30", seed=0, max_steps=40))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=100)  # both test episodes reach truncation
    assert [str(w.message) for w in caught] == []
    env.close()


def test_remote_and_local_pettingzoo_envs_agree(target: str) -> None:
    local = make_env(ascii_map=SMALL_MAP, max_steps=30, seed=3)
    remote = remote_parallel_env(target, EnvSpec(ascii_map=SMALL_MAP, max_steps=30, seed=3))
    obs_l, _ = local.reset(seed=3)
    obs_r, _ = remote.reset(seed=3)
    rng = np.random.default_rng(1)
    while local.agents:
        for a in obs_l:
            assert np.array_equal(obs_l[a]["grid"], obs_r[a]["grid"])
            assert np.array_equal(obs_l[a]["box_mask"], obs_r[a]["box_mask"])
        actions = {a: int(rng.integers(0, 5)) for a in local.agents}
        obs_l, rew_l, term_l, trunc_l, info_l = local.step(actions)
        obs_r, rew_r, term_r, trunc_r, info_r = remote.step(actions)
        assert (rew_l, term_l, trunc_l, info_l) == (rew_r, term_r, trunc_r, info_r)
    assert remote.agents == [] and np.array_equal(local.state(), remote.state())
    remote.close()
