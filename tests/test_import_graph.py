"""jmpc's import graph has no cycles and its layers import only downwards (STYLE.md: data flows one way).

Every ``import``/``from ... import`` in every module counts, at module level or inside a function,
as an edge to the module it names (``from pkg import sub`` is an edge to ``pkg.sub`` when ``sub`` is a
module). Read with :mod:`ast`; nothing is imported.
"""
import ast
import os

import pytest

ROOT = os.path.join(os.path.dirname(__file__), "..", "jmpc")


def _modules():
    mods = {}
    for dirpath, _, files in os.walk(ROOT):
        for f in files:
            if f.endswith(".py"):
                rel = os.path.relpath(os.path.join(dirpath, f), os.path.dirname(ROOT))[:-3].replace(os.sep, ".")
                mods[rel[: -len(".__init__")] if rel.endswith(".__init__") else rel] = os.path.join(dirpath, f)
    return mods


def import_graph() -> dict:
    mods = _modules()
    graph = {m: set() for m in mods}
    for mod, path in mods.items():
        pkg = mod if path.endswith("__init__.py") else mod.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(open(path).read())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = pkg.split(".")
                    base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            else:
                continue
            graph[mod].update(t for t in targets if t in mods and t != mod)
    return graph


def find_cycle(graph: dict):
    state, stack = {}, []

    def visit(v):
        state[v] = 1
        stack.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                return stack[stack.index(w):] + [w]
            if w not in state:
                c = visit(w)
                if c:
                    return c
        state[v] = 2
        stack.pop()
        return None

    for v in sorted(graph):
        if v not in state:
            c = visit(v)
            if c:
                return c
    return None


def test_the_checker_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycles_in_jmpc():
    graph = import_graph()
    assert len(graph) > 40 and graph["jmpc.tune._evaluate"] >= {"jmpc.sim", "jmpc.tune._pipeline"}
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph))


LOWER = ("jmpc.types", "jmpc.data", "jmpc.tasks", "jmpc.sysid", "jmpc.costs", "jmpc.optim", "jmpc.control",
         "jmpc.sim", "jmpc.benchmarks", "jmpc.parallel", "jmpc.workers", "jmpc.plots")


@pytest.mark.parametrize("upper", ["jmpc.tune", "jmpc.cli"])
def test_lower_layers_never_import_the_tuner_or_the_cli(upper):
    graph = import_graph()
    for mod, deps in graph.items():
        if mod.startswith(LOWER):
            bad = [d for d in deps if d == upper or d.startswith(upper + ".")]
            assert not bad, f"{mod} imports {bad}"
