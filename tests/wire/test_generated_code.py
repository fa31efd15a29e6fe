"""The committed generated code is exactly what scripts/gen_protos.py makes from the committed .proto files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
GENERATED = Path("protos") / "sosmarl" / "v1"


def _generated(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in (root / GENERATED).glob("*_pb2*.py*")}


def test_generated_code_matches_the_protos(tmp_path: Path) -> None:
    subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_protos.py"), "--out", str(tmp_path)],
                   check=True, capture_output=True)
    fresh, committed = _generated(tmp_path), _generated(ROOT)
    assert sorted(fresh) == sorted(committed), "generated files added or missing: run scripts/gen_protos.py"
    stale = [name for name in fresh if fresh[name] != committed[name]]
    assert not stale, f"{stale} differ from what the .proto files give: run scripts/gen_protos.py and commit"
    assert len(fresh) == 9  # array, env, policy x (_pb2.py, _pb2.pyi, _pb2_grpc.py)


def test_only_the_conversion_module_touches_message_types() -> None:
    # *_pb2 message modules are for protos/convert.py alone; servers and clients use *_pb2_grpc stubs only.
    users = []
    code = [p for top in ("protos", "env_server", "learner", "actors", "sosmarl", "benchmarks", "scripts", "runstore")
            for p in (ROOT / top).rglob("*.py")]
    for path in code:
        rel = path.relative_to(ROOT)
        if rel.parts[:3] == GENERATED.parts:
            continue
        text = path.read_text(encoding="utf-8")
        if any(f"{name}_pb2 " in text or f"{name}_pb2," in text or f"{name}_pb2\n" in text
               for name in ("array", "env", "policy")):
            users.append(str(rel))
    assert users == [str(Path("protos") / "convert.py")]
