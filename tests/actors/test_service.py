"""The training service end to end on the session's real single-node Ray cluster."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
import ray

from actors.run_config import RunConfig, load_run_config
from actors.run_dir import RunDirectory
from actors.wiring import ActorNames, LearnerDiedError, Progress, WeightStoreLostError, run_training
from learner.checkpoint import latest_checkpoint, load_checkpoint, readable_checkpoint
from tests.actors.tiny_run import TINY


def _config(*extra: str) -> RunConfig:
    return load_run_config(None, [*TINY, *extra])


def _run(tmp_path: Path, name: str, config: RunConfig, **kwargs: object) -> tuple[Progress, RunDirectory, list[Progress]]:
    run_dir = RunDirectory(tmp_path / name)
    run_dir.create(config)
    seen: list[Progress] = []

    def record(p: Progress) -> None:
        seen.append(Progress(**{**p.__dict__, "losses": dict(p.losses)}))
        hook = kwargs.get("hook")
        if callable(hook):
            hook(p)

    stop = kwargs.get("stop")
    resume_from = readable_checkpoint(run_dir.checkpoints)[0] if kwargs.get("resume") else None
    progress = run_training(config, run_dir, on_progress=record, resume_from=resume_from,
                            stop=stop if isinstance(stop, threading.Event) else None)
    return progress, run_dir, seen


def test_short_run_moves_data_weights_and_metrics(ray_cluster: object, tmp_path: Path) -> None:
    # Runs until the scoring nets have trained on probe labels (the probe actor starts in its own
    # process, so how many updates that takes depends on the machine), capped by limits.env_steps.
    config = _config("limits.env_steps=6400")
    stop = threading.Event()

    over_kept = [0]  # progress reports that saw more checkpoints than kept

    def until_scored(p: Progress) -> None:
        found = len(list((tmp_path / "short" / "checkpoints").glob("ckpt_*.pt")))
        over_kept[0] += found > config.limits.keep_checkpoints
        if p.updates >= 10 and "affect_loss" in p.losses:
            stop.set()

    progress, run_dir, seen = _run(tmp_path, "short", config, hook=until_scored, stop=stop)
    assert stop.is_set(), "no scoring update on probe labels within the step cap"
    assert progress.updates >= 10
    assert progress.agent_steps == 2 * progress.env_steps  # two agents
    # weights flowed back: workers sampled with versions published by the learner
    assert progress.worker_version >= 1
    assert [p.updates for p in seen] == sorted(p.updates for p in seen)
    # counterfactual labels reached the learner's scoring update
    assert progress.probe_labels > 0 and progress.label_replay > 0
    assert "affect_loss" in seen[-1].losses and "related_loss" in seen[-1].losses
    assert seen[-1].env_steps > seen[0].env_steps
    assert all(p.policy_lag <= config.learner.max_policy_lag for p in seen)
    records = run_dir.read_jsonl("metrics.jsonl")
    assert len(records) == len(seen) and {"td", "actor"} <= set(records[-1]["losses"])
    assert run_dir.read_jsonl("eval.jsonl")  # periodic and final greedy evaluations
    assert (run_dir.root / "policy.safetensors").is_file()
    prom = (run_dir.root / "metrics.prom").read_text()
    assert "sosmarl_env_steps_total" in prom and "sosmarl_learner_update_seconds_bucket" in prom
    # the time breakdown: every process's phases, exported and in the progress record
    for process, phases in {"learner": ("epochs", "targets", "idle", "weights"),
                            "rollout": ("env", "inference", "weights")}.items():
        assert all(progress.time_breakdown[process][phase] > 0 for phase in phases), progress.time_breakdown
        assert all(f'sosmarl_time_seconds_total{{phase="{phase}",process="{process}"}}' in prom for phase in phases)
    assert records[-1]["time_breakdown"]["learner"]["epochs"] > 0
    ckpt = latest_checkpoint(run_dir.checkpoints)
    assert ckpt is not None and load_checkpoint(ckpt)["counters"]["updates"] == progress.updates
    assert len(list(run_dir.checkpoints.glob("ckpt_*.pt"))) <= config.limits.keep_checkpoints
    # Pruned as soon as each checkpoint completes: one more than kept shows only in the moment before the
    # driver sees it (pruning at the next checkpoint instead showed it for whole checkpoint intervals).
    assert progress.updates >= 10 and over_kept[0] <= 2


def test_killed_rollout_worker_is_replaced(ray_cluster: object, tmp_path: Path) -> None:
    config = _config("limits.env_steps=480")
    names = ActorNames("rollout-kill")
    killed = threading.Event()

    def kill_once(p: Progress) -> None:
        if p.updates >= 3 and not killed.is_set():
            ray.kill(ray.get_actor(names.rollout(0)))
            killed.set()

    progress, _, _ = _run(tmp_path, "rollout-kill", config, hook=kill_once)
    assert killed.is_set() and progress.worker_restarts >= 1
    assert progress.env_steps >= 480


def test_the_moving_average_is_evaluated_checkpointed_and_shipped(ray_cluster: object, tmp_path: Path) -> None:
    import torch

    from learner.trainer import POLICY_AVERAGE_KEY
    from learner.weights_io import load_policy

    config = _config("limits.env_steps=480", "learner.ema_decay=0.9", "probe.num_workers=0")
    progress, run_dir, _ = _run(tmp_path, "ema", config)
    ckpt = latest_checkpoint(run_dir.checkpoints)
    assert ckpt is not None
    learner = load_checkpoint(ckpt)["learner"]
    average, newest = learner[POLICY_AVERAGE_KEY], learner["policy"]
    shipped, version = load_policy(run_dir.policy_path)
    assert version == learner["version"] and progress.updates >= 3
    for name, value in shipped.state_dict().items():  # the final policy file is the average, not the newest
        torch.testing.assert_close(value, average[name])
    assert any(not torch.equal(average[k], newest[k]) for k in newest if newest[k].dtype.is_floating_point)
    assert run_dir.read_jsonl("eval.jsonl") and (run_dir.root / "best_policy.safetensors").is_file()


def test_a_synchronous_service_makes_the_in_process_runners_updates(ray_cluster: object, tmp_path: Path) -> None:
    # With one synchronous rollout worker and no probe actors the service and the in-process runner are the same
    # computation: same initial weights (a function of the seed alone), same batches, same updates.
    from actors.local_runner import LocalRunner
    from actors.wiring import resolve_scenario

    config = _config("limits.env_steps=96", "rollout.num_workers=1", "rollout.synchronous=true",
                     "probe.num_workers=0", "grouping.mode=single", "grouping.order=index")
    _, _, seen = _run(tmp_path, "sync", config)
    runner = LocalRunner(config, resolve_scenario(config))
    local: list[dict[str, float]] = []
    for _ in range(len(seen)):
        runner.step()
        local.append(runner.last_losses)
    assert len(seen) == 3
    for served, own in zip(seen, local, strict=True):
        assert {k: served.losses[k] for k in ("actor", "td", "entropy", "value")} == \
            {k: own[k] for k in ("actor", "td", "entropy", "value")}


def _probe_actor(names: ActorNames, slot: int = 0) -> object:
    """The live probe actor of ``slot`` (the pool names each one ``<run>:probe:<slot>@<ns>``)."""
    found = [n for n in ray.util.list_named_actors() if n.startswith(names.probe(slot) + "@")]
    assert found, "no probe actor of the run is alive"
    return ray.get_actor(max(found, key=lambda n: int(n.rsplit("@", 1)[1])))


def test_killed_probe_actor_is_replaced_and_labels_keep_coming(ray_cluster: object, tmp_path: Path) -> None:
    # auto grouping and one probe worker (TINY): kill the probe actor once labels flow, then run on until
    # the pool has replaced it and its replacement's labels reached the driver.
    config = _config("limits.env_steps=6400")
    assert config.grouping.mode.value == "auto" and config.probe.num_workers == 1
    names = ActorNames("probe-kill")
    stop = threading.Event()
    killed: list[int] = []  # labels seen when the actor was killed
    replaced: list[int] = []  # labels seen when the pool had replaced it

    def kill_once(p: Progress) -> None:
        if not killed and p.probe_labels > 0 and p.updates >= 2:
            killed.append(p.probe_labels)
            ray.kill(_probe_actor(names))
        elif killed and p.probe_restarts and not replaced:
            replaced.append(p.probe_labels)
        elif replaced and p.probe_labels > replaced[0]:
            stop.set()

    progress, run_dir, seen = _run(tmp_path, "probe-kill", config, hook=kill_once, stop=stop)
    assert killed and replaced and stop.is_set(), f"labels after the kill: {[p.probe_labels for p in seen]}"
    assert progress.probe_restarts == 1 and progress.probe_labels > replaced[0] >= killed[0]
    prom = (run_dir.root / "metrics.prom").read_text()
    assert 'sosmarl_worker_restarts_total{role="probe"} 1.0' in prom
    lost = [line for line in prom.splitlines() if line.startswith('sosmarl_probe_requests_total{outcome="lost"}')]
    assert lost and float(lost[0].split()[-1]) >= 1  # the request sent to the dead actor
    assert [p.updates for p in seen] == sorted(set(p.updates for p in seen))  # the run itself went on
    assert latest_checkpoint(run_dir.checkpoints) is not None and run_dir.policy_path.is_file()


def test_killed_learner_resumes_from_its_checkpoint(ray_cluster: object, tmp_path: Path) -> None:
    # With no restarts allowed a dead learner ends the run; `--resume` continues from its checkpoint.
    config = _config("limits.env_steps=640", "cluster.max_learner_restarts=0")
    names = ActorNames("learner-kill")

    def kill_learner(p: Progress) -> None:
        if p.updates >= 5:
            ray.kill(ray.get_actor(names.learner), no_restart=False)

    with pytest.raises(LearnerDiedError):
        _run(tmp_path, "learner-kill", config, hook=kill_learner)
    run_dir = RunDirectory(tmp_path / "learner-kill")
    ckpt = latest_checkpoint(run_dir.checkpoints)
    assert ckpt is not None  # the periodic checkpoint survived the crash, complete
    saved_updates = load_checkpoint(ckpt)["counters"]["updates"]
    assert saved_updates >= 2
    logged = [r["updates"] for r in run_dir.read_jsonl("metrics.jsonl")]
    assert logged[-1] > saved_updates  # the driver logged updates the checkpoint does not hold
    progress, _, seen = _run(tmp_path, "learner-kill", run_dir.load_config(), resume=True)
    assert seen[0].updates == saved_updates + 1  # counters continue from the checkpoint
    assert progress.env_steps >= 640
    logged = [r["updates"] for r in run_dir.read_jsonl("metrics.jsonl")]
    assert logged == sorted(set(logged))  # no update logged twice after the resume


def test_killed_learner_is_restarted_from_its_checkpoint(ray_cluster: object, tmp_path: Path) -> None:
    config = _config("limits.env_steps=640")
    names = ActorNames("learner-restart")
    killed: list[int] = []

    def kill_once(p: Progress) -> None:
        if p.updates >= 5 and not killed:
            killed.append(p.updates)
            ray.kill(ray.get_actor(names.learner), no_restart=False)  # a crash: Ray may restart it

    progress, run_dir, seen = _run(tmp_path, "learner-restart", config, hook=kill_once)
    assert killed and progress.learner_restarts == 1
    assert progress.env_steps >= 640
    assert 'sosmarl_worker_restarts_total{role="learner"} 1.0' in (run_dir.root / "metrics.prom").read_text()
    logged = [r["updates"] for r in run_dir.read_jsonl("metrics.jsonl")]
    assert logged == sorted(set(logged))  # the records past the checkpoint it restarted from were dropped
    assert any(p.updates <= killed[0] for p in seen[seen.index(next(p for p in seen if p.learner_restarts)):])
    ckpt = latest_checkpoint(run_dir.checkpoints)
    assert ckpt is not None and load_checkpoint(ckpt)["counters"]["updates"] == progress.updates
    assert [p.policy_version for p in seen] == sorted(p.policy_version for p in seen)  # versions never go back


def test_killed_weight_store_is_restarted(ray_cluster: object, tmp_path: Path) -> None:
    config = _config("limits.env_steps=480")
    names = ActorNames("store-restart")
    killed = threading.Event()

    def kill_once(p: Progress) -> None:
        if p.updates >= 3 and not killed.is_set():
            ray.kill(ray.get_actor(names.store), no_restart=False)
            killed.set()

    progress, run_dir, seen = _run(tmp_path, "store-restart", config, hook=kill_once)
    assert killed.is_set() and progress.env_steps >= 480 and progress.store_restarts == 1
    assert seen[-1].worker_version > 3  # the workers got weights published after the restart
    assert latest_checkpoint(run_dir.checkpoints) is not None


def test_weight_store_gone_ends_the_run_with_a_checkpoint(ray_cluster: object, tmp_path: Path) -> None:
    config = _config("limits.env_steps=100000")
    names = ActorNames("store-gone")
    seen_updates: list[int] = []

    def kill_for_good(p: Progress) -> None:
        seen_updates.append(p.updates)
        if p.updates == 3:
            ray.kill(ray.get_actor(names.store))  # no restart: the store is gone

    with pytest.raises(WeightStoreLostError):
        _run(tmp_path, "store-gone", config, hook=kill_for_good)
    run_dir = RunDirectory(tmp_path / "store-gone")
    ckpt = latest_checkpoint(run_dir.checkpoints)
    assert ckpt is not None and load_checkpoint(ckpt)["counters"]["updates"] == seen_updates[-1]
    assert run_dir.policy_path.is_file()
