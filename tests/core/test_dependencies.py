"""Dependencies are declared once: pyproject.toml declares them (core and extras), requirements*.txt pin
each of them exactly, to the version installed here, and the package imports nothing it does not declare."""

from __future__ import annotations

import ast
import importlib.metadata as md
import re
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
# requirements files in the venv of `make setup`, and the one `make bench` adds
IN_VENV = ("requirements.txt", "requirements-dev.txt")
PIN_FILES = (*IN_VENV, "requirements-bench.txt")
PACKAGE_DIRS = ("agilesight", "calib", "datasets", "vision", "tracking", "policy_runtime")
OWN = {"agilesight", "calib", "datasets", "vision", "tracking", "policy_runtime"}


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _declared() -> dict[str, Requirement]:
    """Every requirement of pyproject.toml: core, each extra (``agilesight[…]`` references resolved) and
    the build requirement, by normalised name."""
    project = PYPROJECT["project"]
    specs = [*project["dependencies"], *PYPROJECT["build-system"]["requires"]]
    for extra in project["optional-dependencies"].values():
        specs += extra
    reqs = [Requirement(s) for s in specs]
    out: dict[str, Requirement] = {}
    for r in reqs:
        if _norm(r.name) == _norm(project["name"]):
            assert r.extras <= set(project["optional-dependencies"]), r  # a reference to our own extras
            continue
        assert _norm(r.name) not in out or str(out[_norm(r.name)].specifier) == str(r.specifier), (
            f"{r.name}: declared twice with different versions"
        )
        out[_norm(r.name)] = r
    return out


def _pins(file: str) -> dict[str, tuple[str, int]]:
    lines = (ROOT / file).read_text().splitlines()
    header = lines[0]
    assert header.startswith("#") and "pyproject.toml" in header, f"{file}: no header naming pyproject.toml"
    out: dict[str, tuple[str, int]] = {}
    for i, line in enumerate(lines, 1):
        line = line.split("#")[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9._-]+)==([A-Za-z0-9.+!-]+)", line)
        assert m, f"{file}:{i}: {line!r} is not an exact pin NAME==VERSION"
        assert _norm(m.group(1)) not in out, f"{file}:{i}: {m.group(1)} pinned twice"
        out[_norm(m.group(1))] = (m.group(2), i)
    return out


def _all_pins() -> dict[str, tuple[str, str]]:
    out: dict[str, tuple[str, str]] = {}
    for f in PIN_FILES:
        for name, (version, line) in _pins(f).items():
            assert name not in out, f"{f}:{line}: {name} is pinned in {out[name][1]} too"
            out[name] = (version, f)
    return out


def test_every_pin_is_declared_and_every_declaration_pinned() -> None:
    declared, pins = _declared(), _all_pins()
    assert sorted(set(pins) - set(declared)) == [], "pinned but not declared in pyproject.toml"
    assert sorted(set(declared) - set(pins)) == [], "declared in pyproject.toml but pinned nowhere"
    for name, (version, file) in pins.items():
        spec = declared[name].specifier
        assert spec.contains(Version(version), prereleases=True), f"{file}: {name}=={version} outside {spec}"


@pytest.mark.parametrize("file", IN_VENV)
def test_pins_are_the_versions_installed(file: str) -> None:
    for name, (version, line) in _pins(file).items():
        installed = Version(md.version(name))
        # a local build tag (torch's +cpu) is the same release
        msg = f"{file}:{line}: {name}=={version}, the venv has {installed}"
        assert Version(installed.public) == Version(version), msg


def test_torch_is_pinned_exactly_before_the_package_installs() -> None:
    """An unpinned torch would pull a multi-GB CUDA build: make setup installs requirements.txt, then the
    package with --no-deps."""
    assert "torch" in _pins("requirements.txt")
    setup = (ROOT / "Makefile").read_text().split("\n$(STAMP):", 1)[1].split("\n\n", 1)[0]
    assert setup.index("-r requirements.txt") < setup.index("--no-deps")


def _third_party_imports() -> dict[str, str]:
    """Top-level modules the package imports (at any depth in a module) → one file importing it."""
    found: dict[str, str] = {}
    for d in PACKAGE_DIRS:
        for path in sorted((ROOT / d).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for n in names:
                    top = n.split(".")[0]
                    if top not in sys.stdlib_module_names and top not in OWN:
                        found.setdefault(top, str(path.relative_to(ROOT)))
    return found


def test_the_package_imports_only_what_it_declares() -> None:
    declared = set(_declared())
    dists = md.packages_distributions()
    for module, where in _third_party_imports().items():
        owners = {_norm(d) for d in dists.get(module, [])}
        assert owners, f"{where}: imports {module}, which no installed distribution provides"
        msg = f"{where}: imports {module} ({', '.join(sorted(owners))}), undeclared in pyproject.toml"
        assert owners & declared, msg
