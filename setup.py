"""Package discovery for the package-dir mapping of pyproject.toml (metadata lives there).

The domain folders at the repository root install as subpackages of ``agilesight``:
``calib/`` → ``agilesight.calib`` and so on. Every folder below them with an ``__init__.py``
is found here, so a new subpackage needs no edit.
"""

from pathlib import Path

from setuptools import setup

ROOT = Path(__file__).parent
MAPPING = {
    "agilesight": "agilesight",
    "agilesight.calib": "calib",
    "agilesight.datasets": "datasets",
    "agilesight.vision": "vision",
    "agilesight.tracking": "tracking",
    "agilesight.policy_runtime": "policy_runtime",
    "agilesight.app": "app",
}


def _packages() -> list[str]:
    found = []
    for name, folder in MAPPING.items():
        for init in sorted((ROOT / folder).rglob("__init__.py")):
            rel = init.parent.relative_to(ROOT / folder).parts
            if any(part.startswith((".", "__")) for part in rel):
                continue
            found.append(".".join([name, *rel]))
    return found


setup(packages=_packages(), package_dir=MAPPING)
