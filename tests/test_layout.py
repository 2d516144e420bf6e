"""The import structure of kernels/ and sweep/, measured from the code's own imports.

Every import counts: module level, inside functions, under TYPE_CHECKING (a cycle hidden in a
function is still a cycle). Nothing of the project is imported or run: the files are parsed
with ``ast``. The layer table is docs/ARCHITECTURE.md's: each sweep package may import only the
packages below it, and kernels never imports sweep.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("kernels", "sweep")
MAX_LINES = 700
MAX_KERNEL_PARAMETERS = 6

#: what each sweep package may import (besides itself and kernels), docs/ARCHITECTURE.md
MAY_IMPORT = {
    "sweep.config": set(),
    "sweep.store": {"sweep.config"},
    "sweep.engine": {"sweep.store", "sweep.config"},
    "sweep.studies": {"sweep.engine", "sweep.store", "sweep.config"},
    "sweep.trust": {"sweep.engine", "sweep.store", "sweep.config"},
    "sweep.views": {"sweep.engine", "sweep.store", "sweep.config"},
    "sweep.api": {
        "sweep.views",
        "sweep.trust",
        "sweep.studies",
        "sweep.engine",
        "sweep.store",
        "sweep.config",
    },
    "sweep.commands": {
        "sweep.views",
        "sweep.trust",
        "sweep.studies",
        "sweep.engine",
        "sweep.store",
        "sweep.config",
    },
}


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _modules()
TREES = {m: ast.parse(p.read_text()) for m, p in MODULES.items()}


def _resolve(module: str, level: int, name: str | None) -> str:
    if level == 0:
        return name or ""
    base = module.split(".")
    if MODULES[module].name != "__init__.py":
        base = base[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _imports(module: str) -> list[tuple[str, str | None]]:
    """(imported module of the project, the name taken from it or None) of every import."""
    out = []
    for node in ast.walk(TREES[module]):
        if isinstance(node, ast.Import):
            targets = [(a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(module, node.level, node.module)
            targets = []
            for a in node.names:
                sub = f"{base}.{a.name}"
                targets.append((sub, None) if sub in MODULES else (base, a.name))
        else:
            continue
        for target, name in targets:
            while target and target not in MODULES and "." in target:
                target = target.rsplit(".", 1)[0]
            if target in MODULES and target != module:
                out.append((target, name))
    return out


def _is_ancestor_package(module: str, target: str) -> bool:
    return module.startswith(target + ".") and MODULES[target].name == "__init__.py"


EDGES = {
    m: {t for t, _ in _imports(m) if not _is_ancestor_package(m, t)} for m in MODULES
}  # fmt: skip


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node (Tarjan, iterative)."""
    index, low, on, stack, comps, counter = {}, {}, set(), [], [], [0]
    for root in edges:
        if root in index:
            continue
        work = [(root, iter(sorted(edges.get(root, ()))))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    comps.append(sorted(comp))
    return comps


def _package(module: str) -> str:
    """The sweep subpackage a module belongs to (sweep.engine.batch -> sweep.engine), or the
    module itself (sweep.cli, kernels._rk)."""
    parts = module.split(".")
    candidate = ".".join(parts[:2])
    is_pkg = candidate in MODULES and MODULES[candidate].name == "__init__.py"
    return candidate if parts[0] == "sweep" and is_pkg else module


def test_the_checks_see_the_code():
    """The parse finds the packages and their imports (a broken walk passes nothing)."""
    assert {"kernels", "sweep", "sweep.engine.execute", "sweep.config.schema"} <= set(MODULES)
    assert "sweep.store" in EDGES["sweep.engine.execute"]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycles():
    assert _cycles(EDGES) == []


def test_no_private_names_across_modules():
    offenders = [
        f"{m} <- {t}.{name}"
        for m in MODULES
        for t, name in _imports(m)
        if name and name.startswith("_") and not name.startswith("__")
        and not _is_ancestor_package(m, t)
    ]  # fmt: skip
    assert offenders == []


def test_kernels_never_import_sweep():
    assert [m for m in MODULES if m.startswith("kernels") and any(
        t.startswith("sweep") for t in EDGES[m])] == []  # fmt: skip


@pytest.mark.parametrize("package", sorted(MAY_IMPORT))
def test_layers_import_one_way(package):
    """A sweep package imports only the packages below it (docs/ARCHITECTURE.md's table)."""
    allowed = MAY_IMPORT[package] | {package}
    bad = sorted(
        f"{m} -> {t}"
        for m in MODULES
        if _package(m) == package
        for t in EDGES[m]
        if t.startswith("sweep") and _package(t) not in allowed
    )
    assert bad == []


def test_every_sweep_package_has_a_place_in_the_table():
    packages = {_package(m) for m in MODULES if m.startswith("sweep.")}
    subpackages = {p for p in packages if MODULES[p].name == "__init__.py"}
    assert subpackages == set(MAY_IMPORT)


def test_top_level_of_sweep_is_small():
    top = [p for p in (ROOT / "sweep").iterdir() if p.suffix == ".py"]
    subs = [p for p in (ROOT / "sweep").iterdir() if (p / "__init__.py").is_file()]
    assert len(top) <= 8, sorted(p.name for p in top)
    assert len(subs) >= 5, sorted(p.name for p in subs)


def test_every_subpackage_says_what_it_owns_and_may_import():
    for pkg in MAY_IMPORT:
        doc = ast.get_docstring(TREES[pkg]) or ""
        assert "May import" in doc or "may import" in doc, pkg


def test_no_source_file_over_the_limit():
    long = {m: n for m, p in MODULES.items() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert long == {}


def _parameters(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    a = fn.args
    named = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs)
    return named + (a.vararg is not None) + (a.kwarg is not None)


def test_no_kernels_function_takes_more_than_six_parameters():
    wide = sorted(
        f"{m}.{node.name} ({_parameters(node)})"
        for m, tree in TREES.items()
        if m.startswith("kernels")
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and _parameters(node) > MAX_KERNEL_PARAMETERS
    )
    assert wide == []


def test_the_parameter_count_counts_every_kind():
    fn = ast.parse("def f(a, /, b, *c, d, e=1, **g): pass").body[0]
    assert _parameters(fn) == 6
