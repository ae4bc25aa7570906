"""The module import graph of macromol: every module imports, no cycles, no private names across modules.

The graph is read from the source (``ast``), so it has the function-local imports too: a
cycle dodged by importing inside a function is still a cycle here. Importing ``a.b.c``
also runs the package ``a.b``'s ``__init__``, so that is an edge of the graph as well
(except to the importer's own packages, which are being imported already).
"""
from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "macromol"
#: folders of the tree that are not modules of the package
NOT_PACKAGE = {"tests", "docs"}

#: (importer, imported module, name) pairs of private names imported across modules that are
#: accepted, and import cycles accepted (sets of modules): none (issue 18). An entry added
#: here must say why; test_the_allowlists_hold_only_what_is_still_there keeps them honest.
PRIVATE_ALLOWED: set = set()
CYCLES_ALLOWED: list = []


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        if rel.parts[0] in NOT_PACKAGE or any(p.startswith(".") for p in rel.parts):
            continue
        parts = [PACKAGE, *rel.with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _graph():
    """(edges, private): module → modules it imports; (importer, module, name) of private names."""
    edges: dict[str, set] = {}
    private = []
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text(), str(path))
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        targets: set = set()
        bound: dict[str, str] = {}  # a local name bound to a macromol module → that module
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                if module.split(".")[0] != PACKAGE:
                    continue
                for alias in node.names:
                    full = f"{module}.{alias.name}"
                    if full in MODULES:  # ``from . import kernels``: the module itself
                        targets.add(full)
                        bound[alias.asname or alias.name] = full
                        continue
                    targets.add(module)
                    if alias.name.startswith("_") and not alias.name.startswith("__"):
                        private.append((name, module, alias.name))
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] == PACKAGE:
                        targets.add(alias.name)
                        if alias.asname:
                            bound[alias.asname] = alias.name
        for node in ast.walk(tree):
            # ``kernels._update_neighbours``: a private name read off an imported module
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in bound
                    and node.attr.startswith("_") and not node.attr.startswith("__")):
                private.append((name, bound[node.value.id], node.attr))
        # importing a.b.c runs a.b's __init__ (not the importer's own packages: they are under way)
        own = {".".join(name.split(".")[:i]) for i in range(1, len(name.split(".")) + 1)}
        for t in list(targets):
            parts = t.split(".")
            for i in range(1, len(parts)):
                parent = ".".join(parts[:i])
                if parent not in own:
                    targets.add(parent)
        edges[name] = {t for t in targets if t in MODULES and t != name}
    return edges, private


def _cycles(edges) -> list[set]:
    """Strongly connected components of more than one module (Tarjan's algorithm)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_the_import_graph_has_no_cycles():
    edges, _ = _graph()
    cycles = [c for c in _cycles(edges) if c not in CYCLES_ALLOWED]
    assert not cycles, f"import cycles: {[sorted(c) for c in cycles]}"


def test_no_module_imports_a_private_name_of_another():
    _, private = _graph()
    bad = sorted(set(private) - PRIVATE_ALLOWED)
    assert not bad, f"private names imported across modules (importer, module, name): {bad}"


def test_the_allowlists_hold_only_what_is_still_there():
    """An entry fixed by a change leaves the list with it (or the lists would only grow)."""
    edges, private = _graph()
    assert PRIVATE_ALLOWED <= set(private), sorted(PRIVATE_ALLOWED - set(private))
    cycles = _cycles(edges)
    assert all(c in cycles for c in CYCLES_ALLOWED), CYCLES_ALLOWED


# the optional extras: a module that needs one is left out where it is not installed
_OPTIONAL = ("heyoka", "lammps", "dask", "distributed", "asv", "selenium")


def test_every_module_imports_in_a_fresh_interpreter():
    """Every module of the tree, imported in a new process (none loaded before by the tests)."""
    import macromol

    code = ("import importlib, sys, traceback\n"
            "bad = []\n"
            f"for m in {sorted(MODULES)!r}:\n"
            "    try:\n"
            "        importlib.import_module(m)\n"
            "    except ModuleNotFoundError as exc:\n"
            f"        if (exc.name or '').split('.')[0] not in {_OPTIONAL!r}:\n"
            "            bad.append(m + ': ' + traceback.format_exc())\n"
            "    except Exception:\n"
            "        bad.append(m + ': ' + traceback.format_exc())\n"
            "print('\\n'.join(bad))\n"
            "sys.exit(1 if bad else 0)\n")
    # the interpreter finds the macromol these tests import (a work tree or the installed one)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(macromol.__file__).parent.parent),
                                                         os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-5000:]
