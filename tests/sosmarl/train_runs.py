"""``sosmarl train`` in a process of its own, on the smoke arena with a tiny model: start it, wait for its updates.

Shared by the train command's tests, the local-cluster, baselines and job-submit tests.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests.waiting import wait_until

TINY_RUN = [
    "--set", "model.embed_dim=16", "--set", "model.env_cnn_channels=[4, 8]", "--set", "model.box_cnn_channels=[4, 8]",
    "--set", "model.state_dim=16", "--set", "model.mixer_hidden=8", "--set", "model.scoring_hidden=8",
    "--set", "rollout.envs_per_worker=4", "--set", "rollout.length=8", "--set", "limits.eval_episodes=2",
    "--set", "limits.checkpoint_every=1000", "--set", "cluster.num_cpus=2",
]


def start_tiny_run(run_dir: Path, *extra: str, new_session: bool = False) -> subprocess.Popen[str]:
    """``python -m sosmarl train`` on the smoke arena with TINY_RUN for up to 10 minutes (stderr piped).

    ``new_session``: in a session of its own, so that the run and every Ray process it starts form one
    process group the test can kill (``kill_session``).
    """
    return subprocess.Popen(
        [sys.executable, "-m", "sosmarl", "train", "--scenario", "arena-1b2a-10", "--minutes", "10",
         "--run-dir", str(run_dir), *TINY_RUN, *extra],
        cwd=Path(__file__).resolve().parents[2], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        start_new_session=new_session,
    )


def wait_for_updates(proc: subprocess.Popen[str], run_dir: Path, updates: int = 3, timeout: float = 180) -> None:
    """Until ``run_dir/metrics.jsonl`` has ``updates`` records (the run's actors are all up); the run must live."""
    metrics = run_dir / "metrics.jsonl"

    def updated_or_ended() -> bool:
        return proc.poll() is not None or (metrics.is_file() and len(metrics.read_text().splitlines()) >= updates)

    wait_until(updated_or_ended, timeout, interval=0.5, what=f"{updates} progress records in {metrics}")
    assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
