"""The committed generated code is exactly what scripts/gen_protos.py makes from the committed .proto files."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from tests.project import PACKAGES

ROOT = Path(__file__).resolve().parents[2]
GENERATED = Path("protos") / "sosmarl" / "v1"
WIRE_MODULES = ("protos/arrays.py", "env_server/wire.py", "serving/wire.py")
"""The modules that convert to and from the generated message types: the codec and one adaptor per service."""


def _generated(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in (root / GENERATED).glob("*_pb2*.py*")}


@pytest.mark.slow  # starts a process (the fast lane starts none)
def test_generated_code_matches_the_protos(tmp_path: Path) -> None:
    subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_protos.py"), "--out", str(tmp_path)],
                   check=True, capture_output=True)
    fresh, committed = _generated(tmp_path), _generated(ROOT)
    assert sorted(fresh) == sorted(committed), "generated files added or missing: run scripts/gen_protos.py"
    stale = [name for name in fresh if fresh[name] != committed[name]]
    assert not stale, f"{stale} differ from what the .proto files give: run scripts/gen_protos.py and commit"
    assert len(fresh) == 9  # array, env, policy x (_pb2.py, _pb2.pyi, _pb2_grpc.py)


def test_only_the_conversion_modules_touch_message_types() -> None:
    # *_pb2 message modules are for the conversion modules alone: the array codec of the wire and one adaptor per
    # service above it; servers and clients use *_pb2_grpc stubs only.
    users = []
    code = [p for top in (*PACKAGES, "benchmarks", "scripts") for p in (ROOT / top).rglob("*.py")]
    for path in code:
        rel = path.relative_to(ROOT)
        if rel.parts[:3] == GENERATED.parts:
            continue
        text = path.read_text(encoding="utf-8")
        if any(f"{name}_pb2 " in text or f"{name}_pb2," in text or f"{name}_pb2\n" in text
               for name in ("array", "env", "policy")):
            users.append(str(rel))
    assert sorted(users) == sorted(str(Path(*name.split("/"))) for name in WIRE_MODULES)


@pytest.mark.slow  # starts a process (the fast lane starts none)
def test_the_wheel_carries_the_proto_files(tmp_path: Path) -> None:
    """pyproject.toml's package data puts every .proto beside its generated code in a built wheel.

    Built from a copy of the project file and the ``protos`` package (a build writes build/ and *.egg-info
    where it runs), without build isolation: setuptools is the venv's, no download."""
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, tmp_path / name)
    shutil.copytree(ROOT / "protos", tmp_path / "protos", ignore=shutil.ignore_patterns("__pycache__"))
    code = "import sys; from setuptools import build_meta; print(build_meta.build_wheel(sys.argv[1]))"
    built = subprocess.run([sys.executable, "-c", code, str(tmp_path / "dist")], cwd=tmp_path, check=True,
                           capture_output=True, text=True)
    wheel = tmp_path / "dist" / built.stdout.strip().splitlines()[-1]
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
    sources = sorted(p.name for p in (ROOT / GENERATED).glob("*.proto"))
    assert len(sources) == 3
    for name in sources:
        assert f"{GENERATED.as_posix()}/{name}" in names, f"{name} is not packaged (pyproject.toml package-data)"
        assert f"{GENERATED.as_posix()}/{name.replace('.proto', '_pb2.py')}" in names
