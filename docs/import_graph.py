"""The package's import graph between its layers, from the source (no import is run).

    python docs/import_graph.py            # layer-to-layer edge counts and every upward edge
    python docs/import_graph.py --json     # the same, machine-readable

Layers, lowest first: ``core`` (``agilesight/`` less the flight log), ``calib``, ``log`` (the flight log
modules of ``agilesight/``, which carry a camera), ``datasets``, ``vision``, ``tracking``,
``policy_runtime``, and ``app`` on top (the ``app/`` folder: the command line, the demo, the viewer; and
``agilesight/__main__.py``). An edge is *upward* when a module imports one of a higher layer; *deferred*
when the import sits inside a function (it runs only when that code does). Imports under ``if TYPE_CHECKING:``
never run and are not counted.
"""

from __future__ import annotations

import argparse
import ast
import json
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ["core", "calib", "log", "datasets", "vision", "tracking", "policy_runtime", "app"]
#: the folders at the repository root that install as ``agilesight.<folder>``
FOLDERS = ["calib", "datasets", "vision", "tracking", "policy_runtime", "app"]
#: the modules of ``agilesight/`` in the ``log`` layer
LOG = {"flightlog", "flightlog_msgs", "flightlog_read", "profile"}
#: our modules that import torch at their top: a torch-free module may import them inside the function
#: that needs them, so that detecting with ONNX Runtime, or loading an ONNX policy, never imports torch
TORCH_MODULES = {"agilesight.vision.model", "agilesight.vision.loss"}


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts if parts[0] == "agilesight" else ["agilesight", *parts])


def layer(module: str) -> str:
    parts = module.split(".")
    if len(parts) > 1 and parts[1] in FOLDERS:
        return parts[1]
    if len(parts) > 1 and parts[1] == "__main__":
        return "app"
    return "log" if len(parts) > 1 and parts[1] in LOG else "core"


def _resolve(module: str, is_pkg: bool, node: ast.ImportFrom, known: set[str]) -> list[str]:
    """What ``from X import a, b`` imports: module ``X.a`` where that is a module, else ``X``."""
    if node.level == 0:
        base = node.module or ""
    else:
        pkg = module.split(".") if is_pkg else module.split(".")[:-1]
        pkg = pkg[: len(pkg) - node.level + 1]
        base = ".".join(pkg + ([node.module] if node.module else []))
    return sorted({f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names})


def _is_type_checking(node: ast.AST) -> bool:
    """Whether ``node`` is an ``if TYPE_CHECKING:`` block."""
    if not isinstance(node, ast.If):
        return False
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def edges() -> list[dict]:
    """Every import of one agilesight module by another: importer, imported, line, deferred."""
    files = [p for d in ["agilesight", *FOLDERS] for p in sorted((ROOT / d).rglob("*.py"))]
    known = {module_name(p) for p in files}
    out = []
    for path in files:
        mod = module_name(path)
        tree = ast.parse(path.read_text())
        deferred_nodes = {
            id(n)
            for f in ast.walk(tree)
            if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
            for n in ast.walk(f)
        }
        typing_only = {id(n) for b in ast.walk(tree) if _is_type_checking(b) for n in ast.walk(b)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                targets = _resolve(mod, path.name == "__init__.py", node, known)
            else:
                continue
            if id(node) in typing_only:  # ``if TYPE_CHECKING:`` imports never run
                continue
            for t in targets:
                if t.split(".")[0] != "agilesight" or t == "agilesight":
                    continue
                out.append(
                    {
                        "from": mod,
                        "to": t,
                        "file": f"{path.relative_to(ROOT)}:{node.lineno}",
                        "deferred": id(node) in deferred_nodes,
                    }
                )
    return out


def cycles(es: list[dict], top_only: bool = False) -> list[list[str]]:
    """Groups of modules that import each other round a cycle (strongly connected, Tarjan), largest first."""
    graph: dict[str, set[str]] = {}
    for e in es:
        if not (top_only and e["deferred"]):
            graph.setdefault(e["from"], set()).add(e["to"])
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    groups: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(groups, key=len, reverse=True)


def summary() -> dict:
    es = edges()
    counts: Counter = Counter()
    upward = []
    for e in es:
        a, b = layer(e["from"]), layer(e["to"])
        if a != b:
            counts[(a, b, e["deferred"])] += 1
        if LAYERS.index(b) > LAYERS.index(a):
            upward.append({**e, "from_layer": a, "to_layer": b})
    return {
        "edges": len(es),
        "deferred": sum(e["deferred"] for e in es),
        "between_layers": [
            {"from": a, "to": b, "deferred": d, "n": n} for (a, b, d), n in sorted(counts.items())
        ],
        "upward": upward,
        "cycles": cycles(es),
        "cycles_at_module_top": cycles(es, top_only=True),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    s = summary()
    if ap.parse_args().json:
        print(json.dumps(s, indent=1))
        return
    print(f"{s['edges']} imports between agilesight modules, {s['deferred']} of them inside functions")
    print("\nbetween layers (importer -> imported: at module top / inside functions)")
    pairs: dict[tuple[str, str], list[int]] = {}
    for c in s["between_layers"]:
        pairs.setdefault((c["from"], c["to"]), [0, 0])[int(c["deferred"])] += c["n"]
    for (a, b), (top, inner) in sorted(
        pairs.items(), key=lambda x: (LAYERS.index(x[0][0]), LAYERS.index(x[0][1]))
    ):
        mark = "  UPWARD" if LAYERS.index(b) > LAYERS.index(a) else ""
        print(f"  {a:>14} -> {b:<14} {top:4d} / {inner:<4d}{mark}")
    print("\nupward imports (a lower layer importing a higher one):")
    for e in s["upward"]:
        where = "inside a function" if e["deferred"] else "module top"
        print(f"  {e['file']}: {e['from']} -> {e['to']} ({e['from_layer']} -> {e['to_layer']}, {where})")
    print("\nimport cycles (modules importing each other round a loop; counting imports inside functions):")
    for group in s["cycles"]:
        print(f"  {len(group)}: {', '.join(m.removeprefix('agilesight.') for m in group)}")
    print(f"at module top only: {len(s['cycles_at_module_top'])} cycles")


if __name__ == "__main__":
    main()
