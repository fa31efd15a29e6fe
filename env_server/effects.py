"""Per-box local counterfactual effects of a layout, without a core (DESIGN.md 3.3, docs/PROBE.md).

For agent i and alternative action u', the effect set is

    E_i(u') = { b : box b's next state (anchor, delivered flag) under U with u_i := u'
                    differs from its next state under U }

and for a pair (i, j) and a joint deviation (u_i', u_j') likewise with both
actions replaced. They come from the world's one counterfactual kernel
(``env_server.counterfactual``, which also gives the distances), run by a
``BranchEngine`` with grids of its own; a core answers the same questions
(``BoxPushCore.counterfactual_sweep``), so the probe needs no ``EffectSweep``.

Results are padded int32 arrays, ids ascending, -1 padding; the last axis K is
the largest set found in the call (at least 1, at most MAX_EFFECT_BOXES).
"""

from __future__ import annotations

import numpy as np

from env_server.branching import BranchEngine
from env_server.constants import Mode
from env_server.counterfactual import MAX_EFFECT_BOXES
from env_server.layout import Layout
from env_server.state import EnvState

__all__ = ["MAX_EFFECT_BOXES", "EffectSweep"]


class EffectSweep:
    """Effect sets of single and joint deviations on one layout (module docstring). Not thread-safe."""

    def __init__(self, layout: Layout, mode: Mode | str = Mode.CLOSE) -> None:
        self._engine = BranchEngine(layout, mode)
        self.mode = self._engine.mode
        self.layout = layout

    @property
    def n_agents(self) -> int:
        return self.layout.n_agents

    def single(self, state: EnvState, joint_action: np.ndarray) -> np.ndarray:
        """int32 [N, 5, K]: E_i(u') for every agent i and action u' (empty at u' = u_i)."""
        return self._engine.effects(state, joint_action)[0]

    def pairs(self, state: EnvState, joint_action: np.ndarray, pairs: np.ndarray) -> np.ndarray:
        """int32 [P, 5, 5, K]: the effect set of each joint deviation (u_i', u_j') of each pair in pairs int [P, 2]."""
        return self._engine.effects(state, joint_action, pairs, single=False)[1]

    def sweep(self, state: EnvState, joint_action: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both at once, sharing one baseline: (int32 [N, 5, K], int32 [P, 5, 5, K]) with one K."""
        return self._engine.effects(state, joint_action, pairs)
