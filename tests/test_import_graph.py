"""The package's import graph: no cycle between subpackages (the layers contract is `lint-imports`, run by CI)."""

from __future__ import annotations

import grimp


def _subpackage_edges(graph, root: str) -> dict[str, set[str]]:
    subs = sorted(graph.find_children(root))
    return {a: {b for b in subs if b != a and graph.direct_import_exists(importer=a, imported=b, as_packages=True)}
            for a in subs}


def _cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as a list of nodes, or None (depth-first search with colours)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_cycle_finder_finds_one():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_no_import_cycle_between_subpackages():
    graph = grimp.build_graph("softtwin")
    cycle = _cycle(_subpackage_edges(graph, "softtwin"))
    assert cycle is None, "import cycle between subpackages: " + " -> ".join(cycle) + "; " + "; ".join(
        str(sorted(graph.find_shortest_chains(importer=a, imported=b))[:1]) for a, b in zip(cycle, cycle[1:]))


def test_layers_point_down(capsys):
    """The import-linter contract in pyproject.toml: ids/keys/errors -> msgs -> bus -> mcapio -> record/replay
    -> stages and sources -> rigs -> pipeline -> compare/view/gateway -> bench -> cli."""
    from pathlib import Path

    from importlinter.cli import lint_imports

    pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
    code = lint_imports(config_filename=str(pyproject), no_cache=True, no_logo=True)
    assert code == 0, capsys.readouterr().out
