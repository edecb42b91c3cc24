"""The package structure: no import cycles, dependencies point one way, Qt only where it belongs.

The import graph is read statically (``ast``) from every module of ``aam``, ``animator``,
``labeler`` and ``sample_projects``: module-level and function-level imports, absolute and
relative, plus ``importlib.import_module("literal")`` / ``__import__("literal")`` calls. An edge
``a -> b`` means that running some code of ``a`` imports ``b``; a cycle in that graph is a cycle
a reader has to untangle, whether or not Python happens to resolve it at run time.

The second half imports every non-``ui`` module in a fresh interpreter in which ``PySide6``,
``shiboken6`` and ``pyqtgraph`` cannot be imported: the models, solvers and pipelines must work
in a script, a test or a worker process without Qt (``../shared/DESIGN.md``, "Packages").
"""

import ast
import json
import os
import subprocess
import sys
import textwrap

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("aam", "animator", "labeler", "sample_projects")
#: ``importer package -> packages it must never import`` (``labeler -> animator -> aam``)
FORBIDDEN = {"aam": ("animator", "labeler", "sample_projects"), "animator": ("labeler", "sample_projects")}
QT_ROOTS = ("PySide6", "shiboken6", "pyqtgraph")
#: labeler modules that are the workbench's non-GUI core: they must stay importable without Qt
LABELER_CORE = ("labeler.cli", "labeler.placement_service", "labeler.progress", "labeler.project",
                "labeler.recovery")


def discover_modules(root=REPO, packages=PACKAGES):
    """``{module name: file path}`` for every ``.py`` file of ``packages`` under ``root``."""
    mods = {}
    for pkg in packages:
        for dirpath, dirnames, filenames in os.walk(os.path.join(root, pkg)):
            dirnames[:] = sorted(d for d in dirnames if d != "__pycache__"
                                 and os.path.isfile(os.path.join(dirpath, d, "__init__.py")))
            rel = os.path.relpath(dirpath, root).split(os.sep)
            for fn in sorted(filenames):
                if not fn.endswith(".py"):
                    continue
                name = ".".join(rel if fn == "__init__.py" else rel + [fn[:-3]])
                mods[name] = os.path.join(dirpath, fn)
    return mods


def _is_package(path):
    return os.path.basename(path) == "__init__.py"


def _literal_import_call(node):
    """The module name of ``importlib.import_module("x")`` / ``__import__("x")``, else None."""
    if not isinstance(node, ast.Call) or not node.args:
        return None
    f = node.func
    named = (isinstance(f, ast.Attribute) and f.attr == "import_module") or \
        (isinstance(f, ast.Name) and f.id in ("import_module", "__import__"))
    arg = node.args[0]
    if named and isinstance(arg, ast.Constant) and isinstance(arg.value, str) and not arg.value.startswith("."):
        return arg.value
    return None


def raw_imports(name, path):
    """Every import in the module ``name`` at ``path``.

    Returns
    -------
    list of (target, lineno, module_level)
        ``target`` is an absolute dotted name: for ``from a import b`` both ``a.b`` and ``a`` are
        candidates and :func:`import_graph` keeps the one that is a module.
    """
    with open(path, encoding="utf-8") as fh:
        tree = ast.parse(fh.read(), filename=path)
    package = name if _is_package(path) else name.rpartition(".")[0]
    out = []

    def visit(node, module_level):
        for child in ast.iter_child_nodes(node):
            inner = module_level and not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                for a in child.names:
                    out.append(((a.name,), child.lineno, module_level))
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")
                    if child.level > 1:
                        base = base[:-(child.level - 1)]
                    base = ".".join(base + ([child.module] if child.module else []))
                else:
                    base = child.module
                out.append((tuple(f"{base}.{a.name}" for a in child.names if a.name != "*") + (base,),
                            child.lineno, module_level))
            else:
                lit = _literal_import_call(child)
                if lit is not None:
                    out.append(((lit,), child.lineno, module_level))
            visit(child, inner)

    visit(tree, True)
    return out


def _resolve(candidate, modules):
    """The innermost module of ``modules`` that importing ``candidate`` runs, or None."""
    parts = candidate.split(".")
    for k in range(len(parts), 0, -1):
        n = ".".join(parts[:k])
        if n in modules:
            return n
    return None


def import_graph(modules=None):
    """The static import graph of our packages.

    Returns
    -------
    edges : dict
        ``{importer: {imported: (lineno, module_level)}}`` between our own modules. Importing
        ``a.b.c`` also runs the package ``a.b``'s ``__init__``; that edge is kept unless the
        importer lives inside that package (its ``__init__`` ran before the importer did).
    external : dict
        ``{importer: [(top-level name, lineno, module_level)]}`` for third-party imports.
    """
    modules = discover_modules() if modules is None else modules
    edges = {m: {} for m in modules}
    external = {m: [] for m in modules}
    for m, path in modules.items():
        for candidates, line, top in raw_imports(m, path):
            # ``from a.b import c``: ``a.b.c`` when it is a module, else the attribute's module ``a.b``
            targets = [t for t in (_resolve(c, modules) for c in candidates) if t is not None]
            if not targets:
                external[m].append((candidates[-1].split(".")[0], line, top))
                continue
            for t in sorted(set(targets)):
                parts = t.split(".")
                for k in range(1, len(parts) + 1):
                    dep = ".".join(parts[:k])
                    inside = m == dep or m.startswith(dep + ".")
                    if dep != m and dep in modules and (k == len(parts) or not inside):
                        edges[m].setdefault(dep, (line, top))
    return edges, external


def find_cycles(edges):
    """Every strongly connected component with more than one module (or a self-import).

    Returns
    -------
    list of list of str
        One concrete cycle per component, ``[a, b, ..., a]``.
    """
    index, low, on_stack, stack, comps = {}, {}, set(), [], []
    counter = [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in edges.get(v, ()):
                comps.append(sorted(comp))

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(edges) + 100))
    try:
        for v in sorted(edges):
            if v not in index:
                strong(v)
    finally:
        sys.setrecursionlimit(limit)

    cycles = []
    for comp in comps:
        members = set(comp)
        start = comp[0]
        # shortest path back to ``start`` inside the component (breadth first)
        prev, frontier, found = {start: None}, [start], None
        while frontier and found is None:
            nxt = []
            for v in frontier:
                for w in sorted(edges[v]):
                    if w == start:
                        found = v
                        break
                    if w in members and w not in prev:
                        prev[w] = v
                        nxt.append(w)
                if found is not None:
                    break
            frontier = nxt
        path, v = [start], found
        while v is not None and v != start:
            path.append(v)
            v = prev[v]
        cycles.append([start] + path[1:][::-1] + [start])
    return cycles


def describe_cycle(cycle, edges, modules):
    """``a (file:line) -> b (file:line) -> ... -> a`` for an assertion message."""
    steps = []
    for a, b in zip(cycle, cycle[1:]):
        line, top = edges[a][b]
        where = os.path.relpath(modules[a], REPO)
        steps.append(f"{a} --[{where}:{line}{'' if top else ', in a function'}]--> {b}")
    return "\n    ".join(steps)


# ---------------------------------------------------------------------------------------- the graph


def test_import_graph_is_read_from_the_sources():
    """The walker sees the packages and the kinds of imports it must see (a guard against a
    walker that finds nothing and so never reports a cycle)."""
    modules = discover_modules()
    for m in ("aam.training", "aam.fitting.base", "animator.live.pipeline", "animator.ui.live_dock",
              "labeler.main_window", "labeler.train_tab", "sample_projects.demo"):
        assert m in modules, m
    edges, external = import_graph(modules)
    # relative, module level
    assert edges["aam.training"]["aam.procrustes"][1] is True
    # absolute, module level, ``from package.module import name``
    assert "animator.live.pipeline" in edges["animator.ui.live_dock"]
    # function level: the tab imports the dock's thread class inside run_on
    assert edges["animator.ui.animate_tab"]["animator.ui.live_dock"][1] is False
    # third-party imports are kept apart
    assert any(n == "PySide6" for n, _, _ in external["labeler.main_window"])
    assert all(not t.startswith(("numpy", "PySide6")) for t in edges["aam.training"])


def test_find_cycles_reports_a_cycle_with_its_path():
    edges = {"a": {"b": (1, True)}, "b": {"c": (2, False)}, "c": {"a": (3, True)}, "d": {"a": (4, True)}}
    assert find_cycles(edges) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b": (1, True)}, "b": {}}) == []
    mods = {"a": os.path.join(REPO, "a.py"), "b": os.path.join(REPO, "b.py"), "c": os.path.join(REPO, "c.py")}
    text = describe_cycle(["a", "b", "c", "a"], edges, mods)
    assert "a --[a.py:1]--> b" in text and "b --[b.py:2, in a function]--> c" in text


def test_no_import_cycles():
    modules = discover_modules()
    edges, _ = import_graph(modules)
    cycles = find_cycles(edges)
    assert not cycles, "import cycles:\n" + "\n".join(
        f"  {' -> '.join(c)}\n    {describe_cycle(c, edges, modules)}" for c in cycles)


def test_dependencies_point_one_way():
    """``labeler -> animator -> aam``: aam never imports animator or labeler, animator never labeler."""
    modules = discover_modules()
    edges, _ = import_graph(modules)
    bad = []
    for m, deps in sorted(edges.items()):
        forbidden = FORBIDDEN.get(m.split(".")[0], ())
        for d, (line, _) in sorted(deps.items()):
            if d.split(".")[0] in forbidden:
                bad.append(f"{m} imports {d} ({os.path.relpath(modules[m], REPO)}:{line})")
    assert not bad, "imports against the layer rule:\n  " + "\n  ".join(bad)


def _is_ui(module):
    return module == "animator.ui" or module.startswith("animator.ui.")


def test_qt_is_imported_only_by_ui_modules():
    """No module of aam, animator outside ``animator/ui/``, or sample_projects imports Qt itself,
    not even inside a function (labeler is the Qt application and is checked at import time below)."""
    modules = discover_modules()
    _, external = import_graph(modules)
    bad = [f"{m} imports {n} ({os.path.relpath(modules[m], REPO)}:{line})"
           for m, ext in sorted(external.items()) for n, line, _ in ext
           if n in QT_ROOTS and not m.startswith("labeler") and not _is_ui(m)]
    assert not bad, "Qt imported outside the ui modules:\n  " + "\n  ".join(bad)


# ---------------------------------------------------------------------------------------- without Qt


def qt_modules(modules=None):
    """The labeler modules that import Qt when imported: directly at module level, or through a
    module-level import of another module that does (the rest must import without Qt)."""
    modules = discover_modules() if modules is None else modules
    edges, external = import_graph(modules)
    qt = {m for m, ext in external.items() if any(n in QT_ROOTS and top for n, _, top in ext)}
    changed = True
    while changed:
        changed = False
        for m, deps in edges.items():
            if m not in qt and any(top and d in qt for d, (_, top) in deps.items()):
                qt.add(m)
                changed = True
    return qt


def qt_free_modules(modules=None):
    """Every module that must import with Qt unavailable: all but ``animator.ui`` and labeler's Qt modules."""
    modules = discover_modules() if modules is None else modules
    qt = qt_modules(modules)
    return sorted(m for m in modules if not _is_ui(m) and not (m.startswith("labeler") and m in qt))


_NO_QT_SCRIPT = textwrap.dedent(r"""
    import importlib, importlib.abc, json, sys, traceback

    BLOCKED = {blocked!r}

    class NoQt(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"{{name}} is unavailable in this test (Qt-free import check)")
            return None

    for n in list(sys.modules):
        if n.split(".")[0] in BLOCKED:
            del sys.modules[n]
    sys.meta_path.insert(0, NoQt())
    failed = {{}}
    for name in {modules!r}:
        try:
            importlib.import_module(name)
        except BaseException as e:
            failed[name] = "".join(traceback.format_exception_only(type(e), e)).strip()
    leaked = sorted(n for n in sys.modules if n.split(".")[0] in BLOCKED)
    print(json.dumps({{"failed": failed, "leaked": leaked, "imported": len({modules!r}) - len(failed)}}))
""")


def test_qt_modules_are_only_labelers_gui():
    """The split the Qt-free test relies on: labeler's core modules are not counted as Qt modules,
    its widgets are."""
    qt = qt_modules()
    for m in LABELER_CORE:
        assert m not in qt, f"{m} imports Qt at import time"
    for m in ("labeler.main_window", "labeler.train_tab", "labeler.workers", "labeler.editor"):
        assert m in qt, m
    assert not [m for m in qt if not m.startswith("labeler") and not _is_ui(m)]


def test_non_ui_modules_import_without_qt():
    """Import every non-ui module in a fresh interpreter where PySide6 and pyqtgraph do not exist."""
    modules = qt_free_modules()
    assert set(LABELER_CORE) <= set(modules)
    assert "animator.live.pipeline" in modules and "aam.fitting.lucas_kanade" in modules
    script = _NO_QT_SCRIPT.format(blocked=list(QT_ROOTS), modules=modules)
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("QT_QPA_PLATFORM", None)
    r = subprocess.run([sys.executable, "-c", script], cwd=REPO, env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-4000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert not res["failed"], "modules that do not import while Qt is unavailable:\n" + "\n".join(
        f"  {m}: {msg.splitlines()[-1]}" for m, msg in sorted(res["failed"].items()))
    assert res["leaked"] == [] and res["imported"] == len(modules)


def test_the_qt_free_check_catches_a_qt_import(tmp_path):
    """The blocking finder really blocks: a module importing PySide6 fails under it."""
    (tmp_path / "uses_qt.py").write_text("import PySide6.QtCore\n")
    script = _NO_QT_SCRIPT.format(blocked=list(QT_ROOTS), modules=["uses_qt", "json"])
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    r = subprocess.run([sys.executable, "-c", script], cwd=str(tmp_path), env=env, capture_output=True,
                       text=True, timeout=120)
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert list(res["failed"]) == ["uses_qt"] and "unavailable" in res["failed"]["uses_qt"]
    assert res["imported"] == 1


if __name__ == "__main__":  # a quick report: python tests/test_package_layout.py
    mods = discover_modules()
    e, _ = import_graph(mods)
    for c in find_cycles(e):
        print(" -> ".join(c))
        print("    " + describe_cycle(c, e, mods))
    print(len(mods), "modules;", sum(map(len, e.values())), "edges")
    pytest.main([__file__, "-q"])
