"""docs/ARCHITECTURE.md keeps up with the import graph: every import from a lower layer into a higher one that
docs/import_graph.py finds is named there, and the script puts modules in the layers the page describes."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOC = (ROOT / "docs" / "ARCHITECTURE.md").read_text()


def _graph():
    spec = importlib.util.spec_from_file_location("import_graph", ROOT / "docs" / "import_graph.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize(
    ("module", "layer"),
    [
        ("agilesight.objects", "core"),
        ("agilesight.flightlog_read", "core"),
        ("agilesight.demo", "app"),
        ("agilesight.viewer", "app"),
        ("agilesight.cliutil", "app"),
        ("agilesight.calib.camera", "calib"),
        ("agilesight.datasets.synth.render", "datasets"),
        ("agilesight.datasets.tools_cli", "app"),
        ("agilesight.vision.pose.gate", "vision"),
        ("agilesight.vision.detect_cli", "app"),
        ("agilesight.tracking.cli_track", "app"),
        ("agilesight.policy_runtime.cli", "app"),
        ("agilesight.policy_runtime.fly", "policy_runtime"),
    ],
)
def test_modules_sit_in_the_layers_the_page_names(module: str, layer: str) -> None:
    assert _graph().layer(module) == layer


def test_the_graph_sees_imports_inside_functions_and_submodules() -> None:
    es = _graph().edges()
    assert any(e["deferred"] for e in es) and any(not e["deferred"] for e in es)
    # `from agilesight.vision.pose import _kernels` imports the module, not the package
    assert any(
        e["from"] == "agilesight.vision.pose.gate" and e["to"] == "agilesight.vision.pose._kernels"
        for e in es
    )


def test_every_upward_import_is_named_in_architecture_md() -> None:
    # by file (line numbers move with every edit above them)
    named = {Path(f).name for f in re.findall(r"([\w/]+\.py)\b", DOC)}
    for e in _graph().summary()["upward"]:
        path = e["file"].rsplit(":", 1)[0]
        assert Path(path).name in named, (
            f"{e['file']}: {e['from']} imports {e['to']} ({e['from_layer']} → {e['to_layer']}), "
            "not named in docs/ARCHITECTURE.md"
        )
