"""The package installs as one distribution with the domain folders as subpackages."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOMAINS = ["calib", "datasets", "vision", "tracking", "policy_runtime"]


def _listed_packages() -> list[str]:
    found = []
    for top in ["agilesight", *DOMAINS]:
        for init in sorted((ROOT / top).rglob("__init__.py")):
            rel = init.parent.relative_to(ROOT).parts
            found.append(
                ".".join(["agilesight", *rel[1:]] if rel[0] == "agilesight" else ["agilesight", *rel])
            )
    return found


def test_package_dir_mapping_covers_every_domain_folder() -> None:
    text = (ROOT / "setup.py").read_text()
    for d in DOMAINS:
        assert f'"agilesight.{d}": "{d}"' in text


def test_subpackages_import_under_agilesight() -> None:
    for name in _listed_packages():
        importlib.import_module(name)
    import agilesight.calib

    assert Path(agilesight.calib.__file__).parent.name == "calib"


@pytest.mark.slow
def test_non_editable_install_imports_every_subpackage(tmp_path: Path) -> None:
    target = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "--target",
            str(target),
            str(ROOT),
        ],
        check=True,
    )
    code = "import importlib, sys; sys.path.insert(0, sys.argv[1]);" + "".join(
        f"m = importlib.import_module('{n}'); assert sys.argv[1] in m.__file__, m.__file__;"
        for n in _listed_packages()
    )
    subprocess.run([sys.executable, "-c", code, str(target)], check=True, cwd=tmp_path)
    assert not (target / "calib").exists() and not (target / "datasets").exists()
    # the shipped detector (both stages) and policy travel with the package and load from there
    shipped = (
        "import sys; sys.path.insert(0, sys.argv[1]);"
        "from agilesight.vision.detect import shipped_model_path; p = shipped_model_path();"
        "assert sys.argv[1] in str(p), p;"
        "from agilesight.vision.detect import shipped_refiner_path as r;"
        "assert all(sys.argv[1] in str(r(x)) for x in ('refiner', 'corners')), (r(), r('corners'));"
        "from agilesight.vision.refiner import load_refiner; load_refiner(r(), corners=r('corners'));"
        "from agilesight.policy_runtime.fly import SHIPPED_POLICY;"
        "from agilesight.policy_runtime.policy import load_policy;"
        "assert sys.argv[1] in str(SHIPPED_POLICY); load_policy(SHIPPED_POLICY)"
    )
    subprocess.run([sys.executable, "-c", shipped, str(target)], check=True, cwd=tmp_path)
    for rel in ("vision/weights/MODEL_CARD.md", "policy_runtime/models/POLICY_CARD.md"):
        assert (target / "agilesight" / rel).is_file(), rel
