"""The layer order of docs/ARCHITECTURE.md holds: no module imports one of a higher layer, no import cycle
between modules, and the page names every layer the import graph (docs/import_graph.py) puts modules in."""

from __future__ import annotations

import ast
import importlib.util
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
        ("agilesight.progress", "core"),
        ("agilesight.flightlog_read", "log"),
        ("agilesight.profile", "log"),
        ("agilesight.__main__", "app"),
        ("agilesight.app.demo", "app"),
        ("agilesight.app.viewer", "app"),
        ("agilesight.app.cliutil", "app"),
        ("agilesight.calib.camera", "calib"),
        ("agilesight.datasets.synth.render", "datasets"),
        ("agilesight.app.cli_data_tools", "app"),
        ("agilesight.vision.pose.gate", "vision"),
        ("agilesight.app.cli_detect", "app"),
        ("agilesight.app.cli_track", "app"),
        ("agilesight.app.cli_policy", "app"),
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


def test_no_module_imports_a_higher_layer() -> None:
    upward = [
        f"{e['file']}: {e['from']} imports {e['to']} ({e['from_layer']} → {e['to_layer']})"
        for e in _graph().summary()["upward"]
    ]
    assert not upward, "imports against the layer order of docs/ARCHITECTURE.md:\n" + "\n".join(upward)


def test_no_import_cycles() -> None:
    # counting imports inside functions: a cycle closed by a deferred import is a cycle all the same
    assert _graph().summary()["cycles"] == []


def test_the_page_names_every_layer_in_order() -> None:
    g = _graph()
    start = DOC.index("| layer, lowest first |")
    rows = [r for r in DOC[start:].split("\n\n")[0].splitlines()[2:]]
    assert [r.split("|")[1].strip() for r in rows] == g.LAYERS
    for folder in g.FOLDERS:  # every folder that installs as agilesight.<folder> has its row
        assert any(f"`{folder}/`" in r for r in rows), folder


def test_imports_of_our_modules_sit_at_the_top_below_the_app_layer() -> None:
    # the command modules import the domains when a command runs, so that the parser stays cheap, and
    # the modules that import torch are imported where torch is needed; everywhere else the top of a
    # module shows all it depends on
    g = _graph()
    inside = [
        f"{e['file']}: {e['from']} imports {e['to']} inside a function"
        for e in g.edges()
        if e["deferred"] and g.layer(e["from"]) != "app" and e["to"] not in g.TORCH_MODULES
    ]
    assert not inside, "\n".join(inside)


def test_functions_fit_on_a_screen() -> None:
    # 80 lines from def to the last line, docstring included
    long = []
    for folder in ["agilesight", *_graph().FOLDERS]:
        for path in sorted((ROOT / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    n = node.end_lineno - node.lineno + 1
                    if n > 80:
                        long.append(f"{path.relative_to(ROOT)}:{node.lineno}: {node.name} is {n} lines")
    assert not long, "\n".join(long)
