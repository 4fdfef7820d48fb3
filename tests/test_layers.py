"""Architecture: imports point down the stages and no module imports itself in a cycle.

Layers (DESIGN §8, as built), lowest first; a module may import its own layer and those
below: robot and the utilities (benchmarking, distributed) → dynamics → gait → ocp → data →
valuenet → qp → sim → apps; the package's own ``__init__`` (the public facade, e.g.
``vnqp.Controller``) may import any of them. Read from the source with ``ast`` (every
import, also those inside functions), so a lazy upward import is caught too.
"""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1] / "vnqp"
LAYERS = [("robot", "benchmarking", "distributed"), ("dynamics",), ("gait",), ("ocp",),
          ("data",), ("valuenet",), ("qp",), ("sim",), ("apps",), ("__init__",)]
LEVEL = {name: i for i, names in enumerate(LAYERS) for name in names}


def _module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, pathlib.Path]:
    return {_module_name(p): p for p in ROOT.rglob("*.py")}


def _imports(path: pathlib.Path, known: set[str]) -> set[str]:
    """The vnqp modules ``path`` imports (``from vnqp.x import y``: ``vnqp.x.y`` where that
    is a module, else ``vnqp.x``)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "vnqp"}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                and node.module.split(".")[0] == "vnqp":
            for a in node.names:
                full = f"{node.module}.{a.name}"
                out.add(full if full in known else node.module)
    return out


def _stage(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_every_stage_has_a_layer():
    stages = {_stage(m) for m in _modules()}
    assert stages <= set(LEVEL), sorted(stages - set(LEVEL))


def test_no_upward_import():
    mods = _modules()
    bad = []
    for m, path in mods.items():
        for dep in _imports(path, set(mods)):
            if LEVEL[_stage(dep)] > LEVEL[_stage(m)]:
                bad.append(f"{m} -> {dep}")
    assert not bad, "imports pointing up the layers:\n" + "\n".join(sorted(bad))


def test_no_import_cycle():
    """No cycle among modules; a package's ``__init__`` re-exporting its own submodules is
    not an edge back (importing a submodule runs its package's ``__init__`` first)."""
    mods = _modules()
    graph = {}
    for m, path in mods.items():
        deps = _imports(path, set(mods))
        if path.name == "__init__.py":
            deps = {d for d in deps if not d.startswith(m + ".")}
        graph[m] = {d for d in deps if d != m and not m.startswith(d + ".")}
    # Tarjan's strongly connected components.
    index, low, stack, on, sccs = {}, {}, [], set(), []

    def visit(v):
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
                sccs.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    assert not sccs, f"import cycles: {sccs}"
