"""The documented `ray job submit` works as written against a real head with token authentication.

One Ray head for the module, started as deploy/README.md starts one (the venv's `ray start --head`,
`--dashboard-host=127.0.0.1`, RAY_AUTH_MODE=token with a token made by `ray get-auth-token --generate`),
on free ports (never 6379/6380/8265/10001/52365) and in a private temp dir. Its HOME is a private folder
whose `sosmarl` is this checkout (the launcher's `~/sosmarl`) and its PATH has no `python` (a fresh
Debian node: only python3), so the job's `python` resolves only through deploy/runtime-env.yaml.
The tests: a client without the token is refused; the documented command (its run made tiny) reaches
SUCCEEDED, and the command documented before (`--working-dir .` alone) fails with "python: not
found"; a GPU learner on the head's logical GPU, with torch here the CPU build, ends in one line.

The head is ended with SIGTERM to the `ray start --block` process this module started (it stops the
processes it spawned), else SIGKILL to its process group, then any process left whose command line
names the private temp dir. `ray stop` is not used: it ends every Ray process of the machine, other
tests' clusters and other users' runs included.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.sosmarl.train_runs import TINY_RUN as TINY_SETTINGS

ROOT = Path(__file__).resolve().parents[2]
VENV_BIN = ROOT / ".venv" / "bin"
README = ROOT / "deploy" / "README.md"
BARE_PATH = "/usr/bin:/bin"  # a node's PATH outside the venv

TINY_RUN = ["--scenario", "arena-1b2a-10", "--steps", "100", *TINY_SETTINGS]  # joining: no cluster.num_cpus

pytestmark = [
    pytest.mark.skipif(not (VENV_BIN / "ray").is_file(), reason="needs the set-up's .venv (bash scripts/setup.sh)"),
    pytest.mark.timeout(240),
    pytest.mark.ray,
    pytest.mark.slow,
]


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    try:
        for sock in socks:
            sock.bind(("127.0.0.1", 0))
        return [sock.getsockname()[1] for sock in socks]
    finally:
        for sock in socks:
            sock.close()


def _clean_env(home: Path, path: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("RAY_") and k not in {"VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME", "NUMBA_CACHE_DIR"}}
    env.update(HOME=str(home), PATH=path)
    return env


def _http_status(url: str) -> int | None:
    try:
        with urllib.request.urlopen(url, timeout=2) as response:
            return response.status
    except urllib.error.HTTPError as err:
        return err.code
    except OSError:
        return None


@dataclass
class Head:
    dashboard: str  # http://127.0.0.1:PORT, the job API
    gcs: str  # 127.0.0.1:PORT
    home: Path
    tmp: Path

    def env(self, **extra: str) -> dict[str, str]:
        """A client's environment on the head's machine: the head's HOME (its ~/.ray/auth_token), no RAY_* yet."""
        env = _clean_env(self.home, f"{VENV_BIN}:{BARE_PATH}")
        env.update(extra)
        return env


def _processes_naming(text: str) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                if text in (entry / "cmdline").read_bytes().decode(errors="replace"):
                    found.append(int(entry.name))
            except OSError:
                continue
    return found


def _stop_head(proc: subprocess.Popen[bytes], tmp: Path) -> None:
    proc.terminate()  # `ray start --block` stops what it started (about 2 s; a SIGTERM to them all first takes 30)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # our own process group
        proc.wait(timeout=10)
    deadline = time.monotonic() + 10
    while (left := _processes_naming(str(tmp))) and time.monotonic() < deadline:
        for pid in left:  # a Ray process of this head only: its command line names the private temp dir
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.5)


@pytest.fixture(scope="module")
def head() -> Iterator[Head]:
    tmp = Path(tempfile.mkdtemp(prefix="sosmarl-head-", dir="/tmp"))  # short: Ray's socket paths live under it
    home = tmp / "home"
    home.mkdir()
    (home / "sosmarl").symlink_to(ROOT)  # the launcher's checkout, ~/sosmarl
    env = _clean_env(home, BARE_PATH)
    assert shutil.which("python", path=BARE_PATH) is None or "venv" not in shutil.which("python", path=BARE_PATH)
    subprocess.run([str(VENV_BIN / "ray"), "get-auth-token", "--generate"], env=env, check=True,
                   capture_output=True, timeout=60)  # the documented way: ~/.ray/auth_token
    assert (home / ".ray" / "auth_token").is_file()
    gcs, dashboard, client, agent = _free_ports(4)
    log = (tmp / "head.log").open("wb")
    proc = subprocess.Popen(
        [str(home / "sosmarl" / ".venv" / "bin" / "ray"), "start", "--head", "--block", f"--port={gcs}",
         f"--dashboard-port={dashboard}", "--dashboard-host=127.0.0.1", f"--ray-client-server-port={client}",
         f"--dashboard-agent-listen-port={agent}", "--num-cpus=2", "--num-gpus=1", f"--temp-dir={tmp / 'ray'}"],
        env={**env, "RAY_AUTH_MODE": "token"}, cwd=tmp, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
    )
    try:
        url = f"http://127.0.0.1:{dashboard}"
        deadline = time.monotonic() + 90
        while _http_status(f"{url}/api/gcs_healthz") != 200:
            assert proc.poll() is None and time.monotonic() < deadline, (tmp / "head.log").read_text()
            time.sleep(0.5)
        yield Head(url, f"127.0.0.1:{gcs}", home, tmp)
    finally:
        _stop_head(proc, tmp)
        log.close()
        shutil.rmtree(tmp, ignore_errors=True)


def _documented_submit() -> tuple[dict[str, str], list[str]]:
    """deploy/README.md's `export ...` lines and its `ray job submit ... -- python -m sosmarl train ...` command."""
    text = README.read_text().replace("\\\n", " ")
    exports: dict[str, str] = {}
    for line in text.splitlines():
        code = line.split("#", 1)[0].strip()
        if code.startswith("export "):
            for assignment in shlex.split(code)[1:]:
                name, _, value = assignment.partition("=")
                exports[name] = value
        if code.startswith("ray job submit"):
            return exports, shlex.split(code)
    raise AssertionError(f"no `ray job submit` in {README}")


def test_the_head_refuses_a_client_without_the_token(head: Head) -> None:
    modes = json.loads(urllib.request.urlopen(f"{head.dashboard}/api/authentication_mode", timeout=5).read())
    assert modes.get("authentication_mode") == "token", modes
    assert _http_status(f"{head.dashboard}/api/jobs/") == 401
    listed = subprocess.run(["ray", "job", "list", "--address", head.dashboard], env=head.env(),
                            capture_output=True, text=True, timeout=60)  # no RAY_AUTH_MODE: no token is sent
    assert listed.returncode != 0 and "Authentication required" in listed.stdout + listed.stderr


def _tiny_submit(head: Head, run_dir: Path) -> tuple[dict[str, str], list[str]]:
    """The documented command, its dashboard address the test head's, its run a tiny one (and its exports)."""
    exports, command = _documented_submit()
    assert exports.get("RAY_AUTH_MODE") == "token", exports
    client, entry = command[:command.index("--")], command[command.index("--") + 1:]
    assert entry[:4] == ["python", "-m", "sosmarl", "train"] and entry[entry.index("--address") + 1] == "auto", entry
    client[client.index("--address") + 1] = head.dashboard  # the SSH-forwarded dashboard, here on a free port
    tiny = ["python", "-m", "sosmarl", "train", *TINY_RUN, "--address", "auto", "--run-dir", str(run_dir)]
    return exports, [*client, "--", *tiny]


def test_without_the_runtime_env_the_job_finds_no_python(head: Head) -> None:
    """The head's PATH has no `python` (as on a node started outside the venv): the runtime env is what fixes it."""
    exports, command = _tiny_submit(head, head.tmp / "runs" / "bare")
    at = command.index("--runtime-env")
    command[at:at + 2] = ["--working-dir", "."]  # the command this project documented before
    done = subprocess.run(command, env=head.env(**exports), cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode != 0 and "python: not found" in done.stdout + done.stderr, done.stdout + done.stderr


def test_the_documented_ray_job_submit_succeeds(head: Head) -> None:
    run_dir = head.tmp / "runs" / "job"
    exports, command = _tiny_submit(head, run_dir)
    done = subprocess.run(command, env=head.env(**exports), cwd=ROOT, capture_output=True, text=True, timeout=200)
    out = done.stdout + done.stderr
    job = re.search(r"Job '(raysubmit_\w+)' submitted successfully", out)
    assert job, out
    token = (head.home / ".ray" / "auth_token").read_text().strip()
    request = urllib.request.Request(f"{head.dashboard}/api/jobs/{job.group(1)}",
                                     headers={"Authorization": f"Bearer {token}"})
    info = json.loads(urllib.request.urlopen(request, timeout=10).read())
    assert info["status"] == "SUCCEEDED", (info, out)
    assert done.returncode == 0, out
    assert (run_dir / "policy.safetensors").is_file() and list((run_dir / "checkpoints").glob("ckpt_*.pt"))


def test_a_learner_gpu_that_torch_cannot_use_is_one_line(head: Head, tmp_path: Path) -> None:
    """The head has one (logical) GPU, torch here is the CPU build: joining it with a GPU learner ends at once."""
    import torch

    if torch.cuda.is_available():
        pytest.skip("torch here can use a GPU: the learner's request is met")
    done = subprocess.run(
        [sys.executable, "-m", "sosmarl", "train", *TINY_RUN, "--address", head.gcs, "--run-dir", str(tmp_path / "r"),
         "--set", "cluster.learner_num_gpus=1"],
        env=head.env(RAY_AUTH_MODE="token"), cwd=ROOT, capture_output=True, text=True, timeout=180,
    )
    errors = [line for line in done.stderr.splitlines() if line.startswith("error: ")]
    assert done.returncode == 2 and len(errors) == 1, done.stderr
    assert "cluster.learner_num_gpus=1: Ray gave the learner a GPU on node" in errors[0], errors[0]
    assert f"torch {torch.__version__} is a CPU build (no CUDA) there" in errors[0], errors[0]
    assert "Traceback" not in done.stderr, done.stderr
