"""The Blender side's module structure: imports among ``operators/`` and ``ui/`` form no
circle, and runtime state has one owner (``operators.state``)."""

import ast
from pathlib import Path

import bl_util as u

PACKAGES = ("operators", "ui")


def _module(path):
    rel = path.relative_to(u.REPO).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _imports(path, name):
    """Modules of the add-on that ``path`` (module ``name``) imports at module level."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.parse(path.read_text()).body:
        if not isinstance(node, ast.ImportFrom) or not node.level:
            continue
        base = package.split(".")[:len(package.split(".")) - (node.level - 1)] if package else []
        target = ".".join(base + ([node.module] if node.module else []))
        for alias in node.names:
            sub = f"{target}.{alias.name}" if target else alias.name
            found.add(sub if (u.REPO / Path(*sub.split("."))).with_suffix(".py").exists()
                      or (u.REPO / Path(*sub.split(".")) / "__init__.py").exists() else target)
    return found


def _graph():
    graph = {}
    for package in PACKAGES:
        for path in sorted((u.REPO / package).glob("*.py")):
            name = _module(path)
            graph[name] = {m for m in _imports(path, name) if m.split(".")[0] in PACKAGES}
    return graph


def _circle(graph):
    """A list of modules that import each other in a circle, or None."""
    done, path = set(), []

    def visit(node):
        if node in path:
            return path[path.index(node):] + [node]
        if node in done:
            return None
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if found := visit(nxt):
                return found
        path.pop()
        done.add(node)
        return None

    return next((c for n in sorted(graph) if (c := visit(n))), None)


def test_reads_the_imports():
    graph = _graph()
    assert "operators.state" in graph["operators.jobs"]
    assert "operators.jobs" in graph["operators.live"]
    assert "operators.data" in graph["ui"]


def test_no_import_circle():
    assert _circle(_graph()) is None, " -> ".join(_circle(_graph()))
    assert _circle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]  # it finds one


def test_state_module_imports_no_other_operators_module():
    assert _graph()["operators.state"] == set()
