"""The deployment files parse, and name real commands, real flags and real config keys of ours."""

from __future__ import annotations

import json
import re
import shlex
import tomllib
from pathlib import Path

import yaml

from actors.run_config import load_run_config
from runstore.url import check_spec
from sosmarl.cli import _build_parser
from sosmarl.commands.train_cmd import _overrides

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _pinned(package: str) -> str:
    for spec in PYPROJECT["project"]["dependencies"]:
        name, _, version = spec.partition("==")
        if name.split("[")[0] == package:
            return version
    raise AssertionError(f"{package} is not pinned in pyproject.toml")


def _check_sosmarl_command(tokens: list[str]) -> None:
    """``python -m sosmarl train ...``: our parser accepts it and its config file and --set keys load."""
    assert tokens[:3] == ["python", "-m", "sosmarl"], tokens
    args = _build_parser()[0].parse_args(tokens[3:])  # argparse exits on an unknown flag or command
    assert args.command == "train"
    assert args.config is not None and (ROOT / args.config).is_file(), args.config
    load_run_config(ROOT / args.config, _overrides(args))  # every key real, every value valid
    check_spec(args.run_store)


def test_every_yaml_file_parses() -> None:
    files = sorted(DEPLOY.rglob("*.yaml")) + sorted(DEPLOY.rglob("*.yml"))
    assert len(files) >= 4
    for path in files:
        assert list(yaml.safe_load_all(path.read_text())), path


def test_job_file_has_only_real_config_keys() -> None:
    config = load_run_config(DEPLOY / "job-large.yaml")
    assert config.cluster.address == "auto" and config.cluster.learner_num_gpus == 1


def test_rayjob_manifest() -> None:
    job = yaml.safe_load((DEPLOY / "kuberay" / "rayjob.yaml").read_text())
    assert (job["apiVersion"], job["kind"]) == ("ray.io/v1", "RayJob")
    cluster = job["spec"]["rayClusterSpec"]
    assert cluster["rayVersion"] == _pinned("ray")  # the cluster runs the Ray the image has
    # the dashboard (job API) listens beyond loopback for the submitter pod, so token authentication must be on
    assert cluster["authOptions"] == {"mode": "token"}
    assert cluster["headGroupSpec"]["rayStartParams"]["dashboard-host"] == "0.0.0.0"
    ft = cluster["gcsFaultToleranceOptions"]
    assert ft["redisAddress"] and ft["redisPassword"]["valueFrom"]["secretKeyRef"]["name"]
    _check_sosmarl_command(shlex.split(job["spec"]["entrypoint"]))
    assert "redis://" in job["spec"]["entrypoint"]  # the run store lives in the external Redis too
    images = {c["image"] for group in [cluster["headGroupSpec"], *cluster["workerGroupSpecs"]]
              for c in group["template"]["spec"]["containers"]}
    version = PYPROJECT["project"]["version"]
    assert images == {f"sosmarl:{version}", f"sosmarl:{version}-cuda"}, images
    assert all("sosmarl:" + tag in (DEPLOY / "Dockerfile").read_text() for tag in (version, version + "-cuda"))


def test_cluster_launcher_config() -> None:
    config = yaml.safe_load((DEPLOY / "ray-cluster.yaml").read_text())
    assert any("scripts/setup.sh" in c for c in config["setup_commands"])
    head = " ".join(config["head_start_ray_commands"])
    assert "--port=6380" in head  # GCS off 6379: Redis (the run store) may share the host
    assert "--dashboard-host=127.0.0.1" in head and "0.0.0.0" not in head  # the job API off public interfaces
    starts = [c for c in config["head_start_ray_commands"] + config["worker_start_ray_commands"] if " start " in c]
    assert len(starts) == 2 and all(c.startswith("RAY_AUTH_MODE=token ") for c in starts), starts
    assert config["file_mounts"] == {"~/.ray/auth_token": "~/.ray/auth_token"}  # every node gets the token
    # the nodes offer the labels the large job's placement asks for (docs/OPERATIONS.md, "Several nodes")
    placement = load_run_config(DEPLOY / "job-large.yaml").placement
    offered = [json.loads(shlex.split(c.split("--resources=", 1)[1])[0]) for c in starts]
    assert placement.learner in offered[0] and {placement.rollout, placement.probe, placement.evaluation} <= set(offered[1])


def test_the_kuberay_groups_offer_the_labels_the_large_job_places_its_roles_by() -> None:
    job = yaml.safe_load((DEPLOY / "kuberay" / "rayjob.yaml").read_text())
    groups = {g["groupName"]: json.loads(json.loads(g["rayStartParams"]["resources"]))
              for g in job["spec"]["rayClusterSpec"]["workerGroupSpecs"]}
    placement = load_run_config(DEPLOY / "job-large.yaml").placement
    assert placement.learner in groups["learner"]
    assert {placement.rollout, placement.probe, placement.evaluation} <= set(groups["rollout"])


def test_the_job_runtime_env_runs_the_projects_python() -> None:
    env = yaml.safe_load((DEPLOY / "runtime-env.yaml").read_text())
    assert env["working_dir"] == "."
    assert env["env_vars"]["PATH"] == "${HOME}/sosmarl/.venv/bin:${PATH}"  # the launcher's checkout: ~/sosmarl
    config = yaml.safe_load((DEPLOY / "ray-cluster.yaml").read_text())
    assert any(c.startswith("cd ~/sosmarl && ") for c in config["setup_commands"])


def test_ray_job_submit_examples() -> None:
    """Every ``ray job submit ... -- python -m sosmarl ...`` in the deployment docs is a command we accept."""
    found = 0
    for page in (DEPLOY / "README.md", ROOT / "docs" / "OPERATIONS.md"):
        text = page.read_text().replace("\\\n", " ")
        for line in text.splitlines():
            if "ray job submit" in line and " -- " in line:
                entry = line.split(" -- ", 1)[1].strip().strip("`")
                _check_sosmarl_command(shlex.split(entry))
                found += 1
    assert found >= 2


def test_dockerfile_installs_the_pinned_packages() -> None:
    text = (DEPLOY / "Dockerfile").read_text()
    assert re.search(rf"torch=={re.escape(_pinned('torch'))}\b", text)  # torch first and alone, as setup.sh
    assert "pip install -e ." in text  # then exactly pyproject.toml's pins
    for package in PYPROJECT["tool"]["setuptools"]["packages"]["find"]["include"]:
        name = package.rstrip("*")
        assert f"COPY {name} ./{name}" in text, f"the image lacks the package {name}"
