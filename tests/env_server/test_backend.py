"""env_server.backend: the in-process core and the environment service's client are one interface, EnvBackend."""

from __future__ import annotations

import inspect

from env_server.backend import EnvBackend
from env_server.client import EnvClient
from env_server.core import BoxPushCore
from env_server.pz_env import BoxPushParallelEnv
from env_server.scenarios import build_layout, get_scenario

MEMBERS = sorted(name for name in vars(EnvBackend) if not name.startswith("_"))


def test_the_protocol_names_the_core_interface() -> None:
    assert {"layout", "n_envs", "steps", "reset", "step", "observe", "state", "snapshot", "restore", "branch",
            "close"} <= set(MEMBERS)


def test_the_core_and_the_client_have_every_member_of_the_same_kind() -> None:
    core = BoxPushCore(build_layout(get_scenario("arena-1b2a-10"), 0))
    for name in MEMBERS:
        wanted = vars(EnvBackend)[name]
        assert hasattr(core, name), f"BoxPushCore lacks {name}"
        client_member = inspect.getattr_static(EnvClient, name)
        if isinstance(wanted, property):  # the core keeps some as plain attributes, the client as properties
            assert isinstance(client_member, property), f"EnvClient.{name} is not a property"
        else:
            assert callable(getattr(core, name)) and callable(client_member), name
            want = list(inspect.signature(wanted).parameters)
            assert list(inspect.signature(getattr(BoxPushCore, name)).parameters) == want, f"BoxPushCore.{name}"
            assert list(inspect.signature(client_member).parameters) == want, f"EnvClient.{name}"


def test_the_pettingzoo_env_closes_an_in_process_core_as_any_backend() -> None:
    env = BoxPushParallelEnv(build_layout(get_scenario("arena-1b2a-10"), 0), max_steps=5, seed=0)
    env.reset(seed=0)
    env.close()  # the core's close releases nothing, and the env no longer asks which backend it holds
