"""Re-save the shipped policies (``policies/*.safetensors``) with the current code's config metadata.

A policy file carries the model and grouping configs it was saved with (``learner.weights_io.policy_bytes``).
When a new config field is added (with a default that leaves the networks as they are), the shipped files
still load, but their headers no longer equal what the current code writes, which
``tests/learner/test_weights_io.py`` checks. This script loads each file, writes it back through
``policy_bytes`` with its extra metadata kept (run config, scenario, map seed, ...), atomically, and checks
that the tensors are unchanged.

    .venv/bin/python scripts/resave_policies.py [FILE ...]     (default: every policies/*.safetensors)
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import safetensors.torch  # noqa: E402
import torch  # noqa: E402

from common.atomic import atomic_write_bytes  # noqa: E402
from learner.config import ConfigError  # noqa: E402
from learner.weights_io import load_policy, policy_bytes, read_metadata, with_metadata  # noqa: E402

OWN_KEYS = {"format", "schema_version", "policy_version", "model_config", "grouping_config"}
"""The metadata entries ``policy_bytes`` writes itself; the others are kept as they are."""


def _header(data: bytes) -> dict:
    """A safetensors blob's JSON header (safetensors orders the metadata entries as it likes, so bytes of equal
    content can differ: compare headers, not bytes)."""
    (length,) = struct.unpack("<Q", data[:8])
    return json.loads(data[8 : 8 + length])


def resave(path: Path) -> bool:
    """Re-save one policy file when the current code would write another header; True when it did."""
    data = path.read_bytes()
    policy, version = load_policy(path)
    extra = {k: v for k, v in read_metadata(data).items() if k not in OWN_KEYS}
    fresh = with_metadata(policy_bytes(policy, version), extra)
    before, after = safetensors.torch.load(data), safetensors.torch.load(fresh)
    if before.keys() != after.keys() or not all(torch.equal(before[k], after[k]) for k in before):
        raise ConfigError(f"{path}: the re-saved tensors differ from the file's")
    if _header(fresh) == _header(data):
        return False
    atomic_write_bytes(path, fresh)
    return True


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", type=Path)
    args = parser.parse_args(argv)
    files = args.files or sorted((ROOT / "policies").glob("*.safetensors"))
    try:
        for path in files:
            print(f"{path}: {'re-saved' if resave(path) else 'unchanged'}")
    except (ConfigError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
