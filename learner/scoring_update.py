"""The scoring-network update: a replay of labelled samples and one MSE step on sigma and w (DESIGN.md 3.3-3.4).

Labels come from the probe pool at their own pace, possibly long after the
trajectory they belong to; they go into ``ScoringReplay`` whenever they
arrive and the learner trains the affect and related nets from minibatches of
it (docs/PROBE.md, "Training").

``ScoringReplay`` keeps two ring buffers: agent samples (a window of W
observations, the GRU state before it, the carried-back sigma targets) and
pair samples (two agent samples by their serial number, the carried-back w
targets and where they are valid). A pair whose agent sample was overwritten
is stale and never drawn. Windows shorter than W are padded at the end
(``step_valid``), so the GRU always starts from the stored state at step 0.

``scoring_step``: the observation encoder's codes of every window step
(detached: the scoring loss does not train the shared encoder), the affect
GRU replayed from hidden0 over the window (R2D2-style, as acting runs it),
sigma at every valid step against its target; the related net on
``agent_features(codes, hidden)`` of both agents at every step where the pair
is a candidate, against its target. Arrays here are sample-major [B, W, ...]
like ``LabelBatch``; the step transposes to time-major [W, B, ...] for the GRU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from learner.config import ConfigError, LossConfig
from learner.label_batch import LabelBatch
from learner.losses import scoring_losses

__all__ = ["ScoringBatch", "ScoringReplay", "labels_as_batch", "predict_scores", "score_separation", "scoring_step"]


@dataclass(frozen=True)
class ScoringBatch:
    """A minibatch for ``scoring_step``: B agent samples and P pair samples over them."""

    obs: np.ndarray
    """uint8 [B, W, C, 11, 11]: observation grids."""
    box_mask: np.ndarray
    """bool [B, W, x]: box-slot masks."""
    pos: np.ndarray
    """int16 [B, W, 2]: agent cells."""
    hidden0: np.ndarray
    """float32 [B, Hs]: affect-GRU state before the window."""
    sigma: np.ndarray
    """float32 [B, W]: affect targets."""
    step_valid: np.ndarray
    """bool [B, W]: the window has that step (short windows are padded at the end)."""
    affect_sample: np.ndarray
    """bool [B]: drawn as an agent sample (the affect loss uses these; the others are only pair ends)."""
    pair: np.ndarray
    """int64 [P, 2]: pairs as indices into the B agents."""
    w: np.ndarray
    """float32 [P, W]: related targets."""
    w_valid: np.ndarray
    """bool [P, W]: where the related targets count."""


def labels_as_batch(batch: LabelBatch) -> ScoringBatch:
    """One probe reply as a minibatch (every window step valid, every agent an affect sample), to score it."""
    s, w = batch.sigma.shape
    return ScoringBatch(
        obs=batch.obs, box_mask=batch.box_mask, pos=batch.pos, hidden0=batch.hidden0, sigma=batch.sigma,
        step_valid=np.ones((s, w), np.bool_), affect_sample=np.ones(s, np.bool_), pair=batch.pair, w=batch.w,
        w_valid=batch.w_valid,
    )


class ScoringReplay:
    """Bounded ring buffers of agent and pair samples (module docstring); numpy, allocated on the first add."""

    def __init__(self, agent_capacity: int = 8192, pair_capacity: int = 8192, window: int = 8) -> None:
        for name, value in (("agent_capacity", agent_capacity), ("pair_capacity", pair_capacity), ("window", window)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be an integer >= 1, got {value!r}")
        self.agent_capacity = agent_capacity
        self.pair_capacity = pair_capacity
        self.window = window
        self._agents_added = 0  # serial of the next agent sample
        self._pairs_added = 0
        self._arrays: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        """Agent samples stored."""
        return min(self._agents_added, self.agent_capacity)

    @property
    def n_pairs(self) -> int:
        """Pair samples stored whose two agent samples are still stored."""
        return int(self._live_pairs().shape[0])

    @property
    def agents_added(self) -> int:
        """Agent samples added since construction (overwritten ones included)."""
        return self._agents_added

    def _allocate(self, batch: LabelBatch) -> None:
        a, p, w = self.agent_capacity, self.pair_capacity, self.window
        c, x, hs = batch.obs.shape[2], batch.box_mask.shape[2], batch.hidden0.shape[1]
        self._arrays = {
            "obs": np.zeros((a, w, c, batch.obs.shape[3], batch.obs.shape[4]), np.uint8),
            "box_mask": np.zeros((a, w, x), np.bool_),
            "pos": np.zeros((a, w, 2), np.int16),
            "hidden0": np.zeros((a, hs), np.float32),
            "sigma": np.zeros((a, w), np.float32),
            "step_valid": np.zeros((a, w), np.bool_),
            "serial": np.full(a, -1, np.int64),
            "pair_ends": np.full((p, 2), -1, np.int64),
            "w": np.zeros((p, w), np.float32),
            "w_valid": np.zeros((p, w), np.bool_),
        }

    def add(self, batch: LabelBatch) -> None:
        """Store every agent and pair sample of a probe reply (overwriting the oldest when full)."""
        if not isinstance(batch, LabelBatch):
            raise ConfigError(f"ScoringReplay.add needs a LabelBatch, got {type(batch).__name__}")
        if batch.window > self.window:
            raise ConfigError(f"LabelBatch window {batch.window} exceeds the replay's window {self.window}")
        if not self._arrays:
            self._allocate(batch)
        arr = self._arrays
        for name, lead in (("obs", 2), ("box_mask", 2), ("hidden0", 1)):
            got, held = getattr(batch, name).shape[lead:], arr[name].shape[lead:]
            if got != held:
                raise ConfigError(f"LabelBatch.{name} has trailing shape {got}, the replay holds {held}")
        s, w = batch.n_agents, batch.window
        serials = self._agents_added + np.arange(s, dtype=np.int64)  # [S]
        slots = serials % self.agent_capacity
        if s > self.agent_capacity:  # only the last agent_capacity samples of a huge batch survive
            keep = slice(s - self.agent_capacity, s)
            serials, slots = serials[keep], slots[keep]
        else:
            keep = slice(0, s)
        for name in ("obs", "box_mask", "pos", "sigma"):
            arr[name][slots] = 0
            arr[name][slots, :w] = getattr(batch, name)[keep]
        arr["hidden0"][slots] = batch.hidden0[keep]
        arr["step_valid"][slots] = np.arange(self.window) < w
        arr["serial"][slots] = serials
        p = batch.n_pairs
        if p:
            pslots = (self._pairs_added + np.arange(p)) % self.pair_capacity
            arr["pair_ends"][pslots] = self._agents_added + batch.pair
            arr["w"][pslots] = 0
            arr["w"][pslots, :w] = batch.w
            arr["w_valid"][pslots] = False
            arr["w_valid"][pslots, :w] = batch.w_valid
            self._pairs_added += p
        self._agents_added += s

    def _live_pairs(self) -> np.ndarray:
        """int64 [L]: pair slots whose two agent samples are still in the agent buffer."""
        if not self._arrays:
            return np.zeros(0, np.int64)
        ends = self._arrays["pair_ends"][: min(self._pairs_added, self.pair_capacity)]  # [Pn, 2]
        stored = self._arrays["serial"][ends % self.agent_capacity]  # [Pn, 2]
        return np.flatnonzero(np.all((stored == ends) & (ends >= 0), axis=1))

    def sample(self, n_agents: int, n_pairs: int, rng: np.random.Generator) -> ScoringBatch:
        """Draw up to n_agents agent samples and n_pairs live pair samples uniformly, without replacement."""
        if len(self) == 0:
            raise ConfigError("the scoring replay is empty")
        arr = self._arrays
        agent_slots = rng.choice(len(self), size=min(n_agents, len(self)), replace=False)
        live = self._live_pairs()
        pair_slots = rng.choice(live, size=min(n_pairs, live.shape[0]), replace=False)
        end_slots = arr["pair_ends"][pair_slots] % self.agent_capacity  # [P, 2]
        slots, inverse = np.unique(np.concatenate([agent_slots, end_slots.reshape(-1)]), return_inverse=True)
        affect_sample = np.zeros(slots.shape[0], bool)
        affect_sample[inverse[: agent_slots.shape[0]]] = True
        return ScoringBatch(
            obs=arr["obs"][slots], box_mask=arr["box_mask"][slots], pos=arr["pos"][slots],
            hidden0=arr["hidden0"][slots], sigma=arr["sigma"][slots], step_valid=arr["step_valid"][slots],
            affect_sample=affect_sample, pair=inverse[agent_slots.shape[0] :].reshape(-1, 2).astype(np.int64),
            w=arr["w"][pair_slots], w_valid=arr["w_valid"][pair_slots],
        )


def _forward(policy: torch.nn.Module, batch: ScoringBatch) -> dict[str, torch.Tensor]:
    """Predictions, targets and masks of a minibatch, time-major: sigma [W, B], w [W, P]."""
    device = policy.device
    obs = torch.as_tensor(batch.obs, device=device)  # [B, W, C, 11, 11]
    b, w = obs.shape[:2]
    with torch.no_grad():
        flat_mask = torch.as_tensor(batch.box_mask, device=device).reshape(b * w, -1)
        codes = policy.obs_encoder(obs.reshape(b * w, *obs.shape[2:]), flat_mask).reshape(b, w, -1)
    codes_t = codes.transpose(0, 1).contiguous()  # [W, B, d]
    hidden0 = torch.as_tensor(batch.hidden0, device=device)  # [B, Hs]
    no_reset = torch.zeros(w, b, dtype=torch.bool, device=device)  # a window never crosses an episode start
    sigma, states = policy.affect.forward_sequence(codes_t, hidden0, no_reset)  # [W, B], [W, B, Hs]
    step_valid = torch.as_tensor(batch.step_valid, device=device).T  # [W, B]

    features = policy.related.agent_features(codes_t.reshape(w * b, -1), states.reshape(w * b, -1))  # [W*B, Hs]
    positions = torch.as_tensor(batch.pos.astype(np.int64), device=device).transpose(0, 1).reshape(w * b, 2)
    pair = torch.as_tensor(batch.pair, device=device)  # [P, 2]
    offsets = (torch.arange(w, device=device) * b)[:, None, None]  # [W, 1, 1]
    flat_pairs = (pair[None] + offsets).reshape(-1, 2)  # [W*P, 2]: the pair at step t in the flat [W*B] batch
    w_pred = policy.related(features, positions, flat_pairs, policy.grouping_config.neighbour_distance)
    return {
        "sigma": sigma,
        "sigma_label": torch.as_tensor(batch.sigma, device=device).T,  # [W, B]
        "sigma_mask": step_valid & torch.as_tensor(batch.affect_sample, device=device)[None, :],
        "w": w_pred.reshape(w, pair.shape[0]),  # [W, P]
        "w_label": torch.as_tensor(batch.w, device=device).T,  # [W, P]
        "w_mask": torch.as_tensor(batch.w_valid, device=device).T,
    }


def predict_scores(policy: torch.nn.Module, batch: ScoringBatch) -> tuple[np.ndarray, np.ndarray]:
    """The nets' predictions on a minibatch, as trained: sigma float32 [B, W] and w float32 [P, W]."""
    with torch.no_grad():
        out = _forward(policy, batch)
    return out["sigma"].T.float().cpu().numpy(), out["w"].T.float().cpu().numpy()


def scoring_step(
    policy: torch.nn.Module, optimizer: torch.optim.Optimizer, batch: ScoringBatch, loss_config: LossConfig
) -> dict[str, float]:
    """One MSE step on the affect and related nets of ``policy`` (a learner.policy.Policy) from a minibatch.

    ``optimizer`` should hold ``policy.affect`` and ``policy.related`` parameters
    (the encoder gets no gradient here). Returns the losses and mean predictions.
    """
    out = _forward(policy, batch)
    affect_loss, related_loss = scoring_losses(
        out["sigma"], out["sigma_label"], out["sigma_mask"], out["w"], out["w_label"], out["w_mask"],
        loss_config.related_loss,
    )
    loss = loss_config.affect_coef * affect_loss + loss_config.related_coef * related_loss
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    with torch.no_grad():
        sigma_mean = out["sigma"][out["sigma_mask"]].mean() if bool(out["sigma_mask"].any()) else loss.new_zeros(())
        w_mean = out["w"][out["w_mask"]].mean() if bool(out["w_mask"].any()) else loss.new_zeros(())
    return {
        "scoring_loss": float(loss.detach()),
        "affect_loss": float(affect_loss.detach()),
        "related_loss": float(related_loss.detach()),
        "sigma_mean": float(sigma_mean),
        "w_mean": float(w_mean),
    }


def score_separation(policy: torch.nn.Module, batch: ScoringBatch) -> dict[str, float]:
    """How well the predictions separate the label cases of a minibatch (a diagnostic; NaN for an empty case).

    sigma_labelled: mean predicted sigma at valid steps whose target is 1 (an
    agent whose deviation changes a box); sigma_unlabelled: at every valid step
    of agents whose target is 0 over the whole window (never near a box's
    move); w_related / w_unrelated: mean predicted w at valid steps with
    target 1 / 0.
    """
    sigma, w = predict_scores(policy, batch)  # [B, W], [P, W]
    valid = batch.step_valid & batch.affect_sample[:, None]
    never = valid & ~np.any(valid & (batch.sigma > 0), axis=1, keepdims=True)

    def mean(values: np.ndarray, mask: np.ndarray) -> float:
        return float(values[mask].mean()) if mask.any() else float("nan")

    return {
        "sigma_labelled": mean(sigma, valid & (batch.sigma >= 1.0)),
        "sigma_unlabelled": mean(sigma, never),
        "w_related": mean(w, batch.w_valid & (batch.w >= 1.0)),
        "w_unrelated": mean(w, batch.w_valid & (batch.w <= 0.0)),
    }
