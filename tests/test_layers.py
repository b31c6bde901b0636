"""The import layers of docs/architecture.md hold: lint-imports (import-linter) with the
contracts of pyproject.toml, run on the real tree, and benchmarks use no private names."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).parent / "lint-imports"


def _lint_imports(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_every_import_contract_is_kept():
    r = _lint_imports()
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 broken" in r.stdout
    # Every contract of pyproject.toml was checked (none silently skipped).
    assert r.stdout.count(" KEPT") == 6, r.stdout


def test_lint_imports_fails_on_an_import_the_contracts_forbid(tmp_path):
    # The same tool on a contract the tree breaks today (the flight imports the wire format):
    # lint-imports must see the import and fail, so a kept contract means something.
    config = tmp_path / "contracts.toml"
    config.write_text(
        "[tool.importlinter]\n"
        'root_packages = ["quadpayload.sim", "quadpayload.bridge"]\n'
        "[[tool.importlinter.contracts]]\n"
        'name = "flight without the wire"\n'
        'type = "forbidden"\n'
        'source_modules = ["quadpayload.bridge.flight"]\n'
        'forbidden_modules = ["quadpayload.sim.wire"]\n'
    )
    r = _lint_imports(str(config))
    assert r.returncode == 1, r.stdout + r.stderr
    assert "flight without the wire BROKEN" in r.stdout
    assert "quadpayload.bridge.flight.session -> quadpayload.sim.wire.tlog" in r.stdout


def _private_imports(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module:
            own = node.module.split(".")[0] == "benchmarks"
            private_module = any(p.startswith("_") for p in node.module.split(".")[1:])
            for alias in node.names:
                if not own and (private_module or alias.name.startswith("_")):
                    found.append(f"{path.name}:{node.lineno} {node.module}.{alias.name}")
    return found


def test_benchmarks_import_no_private_names_from_the_package():
    found = [f for p in sorted((ROOT / "benchmarks").glob("*.py")) for f in _private_imports(p)]
    assert found == []


def test_the_private_name_check_sees_one(tmp_path):
    p = tmp_path / "bench.py"
    p.write_text("from quadpayload.sim.plant import _dynamics_generated\n")
    assert _private_imports(p) == ["bench.py:1 quadpayload.sim.plant._dynamics_generated"]
