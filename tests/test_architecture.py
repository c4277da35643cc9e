"""Import rules of docs/architecture.md, checked twice: on the real import graph in a fresh interpreter
(what importing the agent side loads), and on the source of every module (every import statement,
including those inside functions that the first check never executes, and `importlib.import_module` or
`__import__` of a literal name). Nothing here skips: a package that stops importing fails the test.

The rules: the agent side (`arbo_mcp.workspace`, `arbo_mcp.server`) imports no other package of ours
but the shared leaf `arbo_mcp.shared`, and nothing of the RL stack, the simulators or the Rerun SDK;
`oracle` and `tasks` never import the server; `arbo_mcp.host` never imports `arbo_mcp.experiments`, and
neither imports the command line (`arbo_mcp.cli`), which sits above both; the proposers in `clients/`
speak MCP only, so of ours they import `arbo_mcp.shared` alone (the usage line they print for the host,
the atomic write), never the server, the workspace, the host, the oracle or the tasks; `arbo_mcp.shared`
imports nothing of ours but itself, and nothing outside the standard library but pydantic; the trusted
side's packages (`host`, `host.agents`, `experiments`, `oracle`, `oracle.executors`) import one another
without a cycle, the agent launch never imports the rest of the host, and the oracle's core never
imports its executors; the package root stays light.
"""

from __future__ import annotations

import ast
import itertools
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import arbo_mcp
from tests.conftest import ROOT

HEAVY = frozenset(
    {
        "oracle",
        "tasks",
        "clients",
        "torch",
        "stable_baselines3",
        "mujoco",
        "gymnasium",
        "gymnasium_robotics",
        "sumo",
        "sumo_rl",
        "libsumo",
        "traci",
        "sumolib",
        "grid2op",
        "lightsim2grid",
        "pettingzoo",
        "rerun",
        "ray",
        "openai",
    }
)
"""Packages the agent side must never load: ours on the trusted side, the RL stack, simulators, Rerun."""

SHARED = "arbo_mcp.shared"
"""The leaf every side may import: the records' vocabulary, the usage line, the atomic write."""
AGENT_SIDE = ("arbo_mcp.workspace", "arbo_mcp.server")
AGENT_SIDE_MAY_IMPORT = ("arbo_mcp", *AGENT_SIDE, SHARED)
"""The only modules of ours the agent side may import (`arbo_mcp` itself is the version string)."""


def imported_by(modules: list[str]) -> set[str]:
    """Every module loaded by importing `modules` in a fresh interpreter; fails if one does not import."""
    probe = (
        "import importlib, json, sys\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        "print(json.dumps(sorted(sys.modules)))"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, f"importing {modules} failed:\n{done.stderr}"
    return set(json.loads(done.stdout))


def modules_of(package: str) -> list[str]:
    """The package and every module below it, found on disk (importing the package must work)."""
    module = __import__(package, fromlist=["_"])
    return [package, *(m.name for m in pkgutil.walk_packages(module.__path__, prefix=f"{package}."))]


def source_files(package: str) -> list[Path]:
    return sorted((ROOT / package.replace(".", "/")).rglob("*.py"))


def package_of(path: Path) -> str:
    """The package a source file's relative imports start from (its folder, as a dotted name)."""
    return ".".join(path.relative_to(ROOT).parent.parts)


def imports_in(path: Path, package: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in the file of `package`, wherever it stands."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    here = package.split(".")
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - node.level + 1]
                name = ".".join([*base, *([node.module] if node.module else [])])
            else:
                name = node.module or ""
            found.append((node.lineno, name))
        elif (
            isinstance(node, ast.Call)
            and _called(node.func) in {"importlib.import_module", "import_module", "__import__"}
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            found.append((node.lineno, node.args[0].value))
    return found


def _called(func: ast.expr) -> str:
    if isinstance(func, ast.Name):
        return func.id
    if isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name):
        return f"{func.value.id}.{func.attr}"
    return ""


def agent_side_violations(name: str) -> bool:
    """True when the agent side may not import `name`."""
    top = name.split(".")[0]
    if top != "arbo_mcp":
        return top in HEAVY
    return not any(
        name == allowed or name.startswith(f"{allowed}.") for allowed in AGENT_SIDE_MAY_IMPORT[1:]
    ) and (name != "arbo_mcp")


def test_the_agent_side_never_loads_the_trusted_side_the_rl_stack_or_a_simulator():
    modules = [m for package in AGENT_SIDE for m in modules_of(package)]
    assert "arbo_mcp.server.app" in modules
    assert "arbo_mcp.workspace.reward_contract" in modules
    loaded = imported_by(modules)
    assert sorted(m for m in loaded if agent_side_violations(m)) == []


@pytest.mark.parametrize("package", AGENT_SIDE)
def test_no_import_statement_of_the_agent_side_names_a_forbidden_module_even_inside_a_function(package):
    files = source_files(package)
    assert files, f"no source found for {package}"
    bad = [
        f"{path.relative_to(ROOT)}:{line} imports {name}"
        for path in files
        for line, name in imports_in(path, package_of(path))
        if agent_side_violations(name)
    ]
    assert bad == []


@pytest.mark.parametrize("package", ["oracle", "tasks"])
def test_the_oracle_and_tasks_never_import_the_server_not_even_inside_a_function(package):
    bad = [
        f"{path.relative_to(ROOT)}:{line} imports {name}"
        for path in source_files(package)
        for line, name in imports_in(path, package_of(path))
        if name == "arbo_mcp.server" or name.startswith("arbo_mcp.server.")
    ]
    assert bad == []


def test_the_oracle_and_tasks_never_load_the_server():
    loaded = imported_by(
        ["oracle", "oracle.learner", "oracle.scorer", "tasks", "tasks.reacher", "tasks.checker"]
    )
    assert not [m for m in loaded if m.startswith("arbo_mcp.server")]


LAYERS = [
    ("arbo_mcp.host", ("arbo_mcp.experiments", "arbo_mcp.cli")),
    ("arbo_mcp.experiments", ("arbo_mcp.cli",)),
]
"""The trusted side's layers, bottom up: the host, the experiments over many hosts (which may import the
host: the run options, run.toml), and the `arbo` command line over both, which nothing imports."""


@pytest.mark.parametrize(("package", "above"), LAYERS)
def test_host_never_imports_experiments_and_neither_imports_the_command_line(package, above):
    bad = [
        f"{path.relative_to(ROOT)}:{line} imports {name}"
        for path in source_files(package)
        for line, name in imports_in(path, package_of(path))
        if any(name == a or name.startswith(f"{a}.") for a in above)
    ]
    assert bad == []


def test_the_command_line_is_the_layer_that_imports_both_host_and_experiments():
    names = {name for path in source_files("arbo_mcp.cli") for _, name in imports_in(path, package_of(path))}
    assert any(n.startswith("arbo_mcp.host.") for n in names)
    assert any(n.startswith("arbo_mcp.experiments") for n in names)
    loaded = imported_by(["arbo_mcp.host.loop", "arbo_mcp.host.runconfig", "arbo_mcp.experiments.runner"])
    assert not [m for m in loaded if m.startswith("arbo_mcp.cli")]


def test_the_package_root_is_light():
    assert arbo_mcp.__version__
    loaded = imported_by(["arbo_mcp"])
    assert not [m for m in loaded if m.split(".")[0] in HEAVY or m.startswith("arbo_mcp.")]


def test_the_source_scan_sees_imports_inside_functions_relative_imports_and_import_module(tmp_path):
    fake = tmp_path / "_scan_probe.py"
    text = (
        "import json\n"
        "from . import guard\n"
        "from ..host import loop\n"
        "def later():\n"
        "    import torch\n"
        "    from oracle import evaluate\n"
        "    importlib.import_module('tasks.reacher')\n"
        "    return __import__('rerun')\n"
    )
    fake.write_text(text)
    found = imports_in(fake, "arbo_mcp.server")
    assert found == [
        (1, "json"),
        (2, "arbo_mcp.server"),
        (3, "arbo_mcp.host"),
        (5, "torch"),
        (6, "oracle"),
        (7, "tasks.reacher"),
        (8, "rerun"),
    ]
    assert [name for _, name in found if agent_side_violations(name)] == [
        "arbo_mcp.host",
        "torch",
        "oracle",
        "tasks.reacher",
        "rerun",
    ]


def _within(name: str, package: str) -> bool:
    return name == package or name.startswith(f"{package}.")


# The shared leaf and the clients.


def test_the_shared_leaf_imports_only_the_standard_library_pydantic_and_itself():
    files = source_files(SHARED)
    assert files, f"no source found for {SHARED}"
    bad = [
        f"{path.relative_to(ROOT)}:{line} imports {name}"
        for path in files
        for line, name in imports_in(path, package_of(path))
        if not _within(name, SHARED)
        and name.split(".")[0] not in (*sys.stdlib_module_names, "__future__", "pydantic")
    ]
    assert bad == []
    loaded = imported_by(modules_of(SHARED))
    assert sorted(m for m in loaded if m.startswith("arbo_mcp.") and not _within(m, SHARED)) == []


def clients_violation(name: str) -> bool:
    """True when a proposer in `clients/` may not import `name`."""
    top = name.split(".")[0]
    if top == "arbo_mcp":
        return name != "arbo_mcp" and not _within(name, SHARED)
    return top in ("oracle", "tasks")


def test_no_import_statement_of_the_clients_names_the_server_the_host_the_oracle_or_the_tasks():
    files = source_files("clients")
    assert any(path.name == "__main__.py" for path in files)
    bad = [
        f"{path.relative_to(ROOT)}:{line} imports {name}"
        for path in files
        for line, name in imports_in(path, package_of(path))
        if clients_violation(name)
    ]
    assert bad == []


def test_the_clients_load_nothing_of_ours_but_the_shared_leaf():
    modules = modules_of("clients")
    assert {
        "clients.openai_agent.__main__",
        "clients.baselines.__main__",
        "clients.scripted.__main__",
    } <= set(modules)
    loaded = imported_by(modules)
    assert sorted(m for m in loaded if clients_violation(m)) == []


# No package cycle on the trusted side.

TRUSTED_PACKAGES = (
    "arbo_mcp.host",
    "arbo_mcp.host.agents",
    "arbo_mcp.experiments",
    "oracle",
    "oracle.executors",
)
"""The packages whose import graph must be acyclic; a module belongs to the longest one it lies in."""


def package_node(name: str) -> str | None:
    """The trusted package `name` lies in (the longest that holds it), or None."""
    holding = [p for p in TRUSTED_PACKAGES if _within(name, p)]
    return max(holding, key=len) if holding else None


def package_graph() -> dict[tuple[str, str], list[str]]:
    """Every import between two trusted packages, as (importer, imported) -> where, from the source of
    every module (imports inside functions and under TYPE_CHECKING included)."""
    edges: dict[tuple[str, str], list[str]] = {}
    for root in ("arbo_mcp.host", "arbo_mcp.experiments", "oracle"):
        for path in source_files(root):
            module = package_of(path) if path.name == "__init__.py" else f"{package_of(path)}.{path.stem}"
            here = package_node(module)
            for line, name in imports_in(path, package_of(path)):
                there = package_node(name)
                if there is not None and there != here:
                    edges.setdefault((here, there), []).append(
                        f"{path.relative_to(ROOT)}:{line} imports {name}"
                    )
    return edges


def cycles(edges: set[tuple[str, str]]) -> list[list[str]]:
    """The groups of nodes that reach one another along `edges` (each sorted), in sorted order."""
    nodes = sorted({n for edge in edges for n in edge})
    reach = {(a, b) for a, b in edges}
    for k, i, j in itertools.product(nodes, repeat=3):  # Floyd-Warshall's closure: k outermost
        if (i, k) in reach and (k, j) in reach:
            reach.add((i, j))
    groups = {tuple(sorted({a} | {b for b in nodes if (a, b) in reach and (b, a) in reach})) for a in nodes}
    return sorted(list(g) for g in groups if len(g) > 1)


def test_the_cycle_finder_names_every_package_of_a_cycle_and_nothing_outside_it():
    assert cycles({("a", "b"), ("b", "c"), ("c", "a"), ("c", "d"), ("d", "e")}) == [["a", "b", "c"]]
    assert cycles({("a", "b"), ("b", "a"), ("c", "d"), ("d", "c"), ("b", "c")}) == [["a", "b"], ["c", "d"]]
    assert cycles({("a", "b"), ("b", "c")}) == []


def test_the_trusted_packages_import_one_another_without_a_cycle():
    graph = package_graph()
    # The graph is read from the real source: these edges are the design, not an accident.
    assert {
        ("arbo_mcp.host", "arbo_mcp.host.agents"),
        ("arbo_mcp.host", "oracle"),
        ("oracle.executors", "oracle"),
    } <= set(graph)
    found = cycles(set(graph))
    where = {edge: graph[edge] for edge in graph if any(set(edge) <= set(c) for c in found)}
    assert found == [], where


def test_the_agent_launch_never_imports_the_rest_of_the_host():
    assert package_graph().get(("arbo_mcp.host.agents", "arbo_mcp.host")) is None


def test_the_oracles_core_never_imports_its_executors():
    """The executors layer above the core (evaluate, the job, the result): `oracle.executors` is where
    the batch and the executors are imported from, never re-exported by the oracle's root."""
    assert package_graph().get(("oracle", "oracle.executors")) is None
