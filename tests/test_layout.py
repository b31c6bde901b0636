"""The tree's layout: every sub-package installs, its data files ship, and no module grows past
600 lines but the (at most two) that docs/architecture.md names with a reason."""

from __future__ import annotations

import importlib.resources
import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
SETUPTOOLS = PYPROJECT["tool"]["setuptools"]
#: Generated from the symbolic derivation and from the dialect XML: never edited by hand.
GENERATED = {"sim/plant/_dynamics_generated.py", "sim/wire/dialect/quadpayload.py"}
MAX_LINES = 600
MAX_ALLOWED_LINES = 800


def _package_of(folder: Path) -> str:
    """The import name of a folder under a package-dir root (sim/plant -> quadpayload.sim.plant)."""
    rel = folder.relative_to(ROOT).as_posix()
    for name, root in SETUPTOOLS["package-dir"].items():
        if rel == root or rel.startswith(root + "/"):
            return name + rel[len(root) :].replace("/", ".")
    raise AssertionError(f"{rel} lies under no package-dir root of pyproject.toml")


def _package_folders() -> list[Path]:
    roots = [ROOT / r for r in SETUPTOOLS["package-dir"].values()]
    return sorted(init.parent for r in roots for init in r.rglob("__init__.py"))


def test_every_folder_with_an_init_is_a_listed_package():
    folders = _package_folders()
    assert {f.relative_to(ROOT).as_posix() for f in folders} >= {"sim", "bridge", "firmware_params"}
    listed = SETUPTOOLS["packages"]
    missing = sorted(_package_of(f) for f in folders if _package_of(f) not in listed)
    assert missing == [], f"add {missing} to [tool.setuptools] packages in pyproject.toml"


def test_every_listed_package_has_a_folder():
    listed = set(SETUPTOOLS["packages"])
    assert listed <= {_package_of(f) for f in _package_folders()}


def test_package_data_ships():
    for package, patterns in SETUPTOOLS["package-data"].items():
        assert package in SETUPTOOLS["packages"]
        installed = importlib.resources.files(package)
        for pattern in patterns:
            folder, _, glob = pattern.rpartition("/")
            found = [p for p in (installed / folder if folder else installed).iterdir()
                     if Path(p.name).match(glob)]  # fmt: skip
            assert found, f"no {pattern} in the installed {package}"


def allowed_long_modules() -> dict[str, str]:
    """The modules docs/architecture.md allows over 600 lines, path -> reason."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    section = text.split("## Modules over 600 lines", 1)[1].split("\n## ", 1)[0]
    return dict(re.findall(r"^- `([\w/]+\.py)`: (.+)$", section, re.M))


def _lines(path: Path) -> int:
    return len(path.read_text().splitlines())


def test_no_module_over_600_lines_but_the_named_ones():
    allowed = allowed_long_modules()
    assert len(allowed) <= 2, allowed
    folders = [*SETUPTOOLS["package-dir"].values(), "benchmarks"]
    sizes = {
        p.relative_to(ROOT).as_posix(): _lines(p)
        for f in folders
        for p in (ROOT / f).rglob("*.py")
        if p.relative_to(ROOT).as_posix() not in GENERATED
    }
    over = {p: n for p, n in sizes.items() if n > MAX_LINES and p not in allowed}
    assert over == {}, "split these, or name them (at most two) in docs/architecture.md"
    for p in allowed:
        assert p in sizes, f"docs/architecture.md names {p}, which does not exist"
        assert sizes[p] <= MAX_ALLOWED_LINES, f"{p}: {sizes[p]} lines, over {MAX_ALLOWED_LINES}"
