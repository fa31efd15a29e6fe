"""Label batches of known content for the scoring replay's tests: sample ids ride in the hidden state and sigma.

Shared by tests/learner/test_scoring_update.py and test_trainer.py.
"""

from __future__ import annotations

import numpy as np

from learner.label_batch import LabelBatch


C, X, HS = 9, 3, 16


def make_batch(rng: np.random.Generator, s: int, p: int, w: int, first_id: int) -> LabelBatch:
    """Agent sample i carries its id first_id + i in hidden0[:, 0] and sigma; pair q ends (q, q + 1) mod s, w = id."""
    ids = first_id + np.arange(s)
    pair = np.stack([np.arange(p) % s, (np.arange(p) + 1) % s], axis=1).astype(np.int64)
    hidden0 = rng.standard_normal((s, HS)).astype(np.float32)
    hidden0[:, 0] = ids
    return LabelBatch(
        key=(0, 0, first_id), agent_id=np.arange(s, dtype=np.int64),
        obs=rng.integers(0, 2, size=(s, w, C, 11, 11), dtype=np.uint8), box_mask=rng.random((s, w, X)) < 0.5,
        pos=rng.integers(1, 20, size=(s, w, 2)).astype(np.int16), hidden0=hidden0,
        sigma=np.repeat(ids[:, None], w, axis=1).astype(np.float32), pair=pair,
        w=np.repeat((first_id + pair[:, :1]).astype(np.float32), w, axis=1), w_valid=np.ones((p, w), dtype=bool),
        created_at=0.0, labels_computed=s * w + p * w, compute_seconds=0.0,
    )
