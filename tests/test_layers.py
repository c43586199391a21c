"""The package layers import one way, with no loops and no private names across modules.

Layers (folder: Python package), each importing only the ones listed:

- ``core``   (``lightslab.core``): scene model, scene files, glTF, animation, geometry, slab
  math, hull, meshes, errors — nothing of the project;
- ``gl``     (``lightslab.gl``): contexts, limits, timers, stencil, shader loading, GPU meshes
  → core;
- ``image``  (``lightslab.image``): sRGB files, image IO, metrics → core;
- ``bake``   (``lightslab.bake``): baker, bundle format, cache, VQ → core, gl, image;
- ``render`` (``lightslab.render``): light-field, raster and exact renderers → core, gl,
  image, bake;
- ``viewer`` (``lightslab.viewer``): the GUI → render, bake, core, gl, image;
- ``bench``  (``lightslab.bench``) → anything but the CLI;
- ``lightslab.cli`` → anything; nothing imports it.

First-party imports stand at module top (an import inside a function hides the graph);
imports inside functions are kept only for heavy or optional third-party packages.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {
    "core": "lightslab.core",
    "gl": "lightslab.gl",
    "image": "lightslab.image",
    "bake": "lightslab.bake",
    "render": "lightslab.render",
    "viewer": "lightslab.viewer",
    "bench": "lightslab.bench",
    "shaders": "lightslab.shaders",
    "lightslab": "lightslab",
}
ALLOWED = {
    "core": set(),
    "gl": {"core"},
    "image": {"core"},
    "bake": {"core", "gl", "image"},
    "render": {"core", "gl", "image", "bake"},
    "viewer": {"core", "gl", "image", "bake", "render"},
    "bench": {"core", "gl", "image", "bake", "render", "viewer"},
    "shaders": set(),
    "lightslab": set(),
    "cli": {"core", "gl", "image", "bake", "render", "viewer", "bench", "shaders", "lightslab"},
}


@dataclass(frozen=True)
class Edge:
    source: str  # importing module, dotted
    target: str  # imported module, dotted
    name: str | None  # the name taken with ``from target import name``
    in_function: bool
    where: str  # file:line


def layer_of(module: str) -> str:
    if module == "lightslab.cli":
        return "cli"
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in ALLOWED else "lightslab"


def modules(root: Path) -> dict[str, Path]:
    found = {}
    for folder, package in PACKAGES.items():
        for path in sorted((root / folder).glob("*.py")):
            found[package if path.stem == "__init__" else f"{package}.{path.stem}"] = path
    return found


def edges(root: Path) -> list[Edge]:
    mods = modules(root)
    out = []
    for name, path in mods.items():
        package = name if path.stem == "__init__" else name.rsplit(".", 1)[0]
        tree = ast.parse(path.read_text(), str(path))
        functions = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]
        inside = {id(n) for f in functions for n in ast.walk(f) if n is not f}
        for node in ast.walk(tree):
            where = f"{path.relative_to(root)}:{getattr(node, 'lineno', 0)}"
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                if target.split(".")[0] != "lightslab":
                    continue
                for alias in node.names:
                    sub = f"{target}.{alias.name}"
                    if sub in mods:  # ``from package import module``
                        out.append(Edge(name, sub, None, id(node) in inside, where))
                    else:
                        out.append(Edge(name, target, alias.name, id(node) in inside, where))
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] == "lightslab":
                        out.append(Edge(name, alias.name, None, id(node) in inside, where))
    return out


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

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
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def violations(root: Path) -> list[str]:
    mods = modules(root)
    problems = []
    graph: dict[str, set[str]] = {}
    for e in edges(root):
        if e.target not in mods and e.target not in PACKAGES.values():
            problems.append(f"{e.where}: {e.source} imports {e.target}, which does not exist")
            continue
        src, dst = layer_of(e.source), layer_of(e.target)
        if e.target == "lightslab.cli":
            problems.append(f"{e.where}: {e.source} imports the CLI (nothing may)")
        elif src != dst and dst not in ALLOWED[src]:
            problems.append(f"{e.where}: {e.source} ({src}) imports {e.target} ({dst}): wrong way")
        if e.name is not None and e.name.startswith("_") and e.source != e.target:
            problems.append(f"{e.where}: {e.source} imports the private name {e.target}.{e.name}")
        if e.in_function:
            problems.append(f"{e.where}: {e.source} imports {e.target} inside a function")
        if e.source != e.target:
            graph.setdefault(e.source, set()).add(e.target)
    for comp in cycles(graph):
        problems.append("import loop between " + ", ".join(comp))
    return problems


def test_layers_import_one_way() -> None:
    problems = violations(ROOT)
    assert not problems, "\n".join(problems)


def _tree(tmp: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = tmp / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return tmp


def test_the_check_catches_planted_faults(tmp_path: Path) -> None:
    """Each kind of fault planted in a small tree is reported (the check can fail)."""
    clean = {
        "core/__init__.py": "",
        "core/scene.py": "X = 1\n",
        "gl/__init__.py": "",
        "gl/context.py": "from lightslab.core.scene import X\n",
        "render/__init__.py": "",
        "render/frame.py": "from lightslab.gl import context\nfrom lightslab.core import scene\n",
        "lightslab/__init__.py": "",
        "lightslab/cli.py": "from lightslab.render import frame\n",
    }
    assert violations(_tree(tmp_path / "clean", clean)) == []
    planted = {
        "wrong way": {"core/scene.py": "from lightslab.render.frame import Y\n"},
        "loop": {
            "gl/context.py": "from lightslab.core.scene import X\nfrom lightslab.gl.more import Z\n",
            "gl/more.py": "from lightslab.gl.context import W\n",
        },  # fmt: skip
        "private": {"render/frame.py": "from lightslab.gl.context import _hidden\n"},
        "in a function": {"render/frame.py": "def f():\n    from lightslab.core import scene\n"},
        "the CLI": {"render/frame.py": "from lightslab import cli\n"},
    }
    expect = {"wrong way": "wrong way", "loop": "import loop", "private": "private name",
              "in a function": "inside a function", "the CLI": "imports the CLI"}  # fmt: skip
    for fault, files in planted.items():
        found = violations(_tree(tmp_path / fault.replace(" ", "_"), {**clean, **files}))
        assert any(expect[fault] in p for p in found), (fault, found)
