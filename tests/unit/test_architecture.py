"""The architecture's rules, checked on the source: the dependency direction, no import
cycles between modules, and no wall-clock read inside the clock-free core (the node, the
flight logic, guidance, control, models, estimation and the emulated vehicle take time from
their caller, so that the in-process runner, the lock-step processes, the wall-clock
processes and the replay drive the same code)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("onboard", "sim_vehicle", "gcs")
CLOCK_FREE = ("onboard/node.py", "onboard/flight.py", "onboard/guidance", "onboard/control", "onboard/model",
              "onboard/estimation", "sim_vehicle/vehicle")
WALL_CLOCK = re.compile(r"\btime\.(time|monotonic|perf_counter|sleep)(_ns)?\(|\bdatetime\.now\(")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(parts)] = path
    return out


def _imports(path: Path, name: str, modules: dict[str, Path]) -> set[str]:
    """Every project module `path` imports, at any depth of the file (a function-level import
    closes a cycle just as well)."""
    out = set()
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                here = name.split(".") if is_pkg else name.split(".")[:-1]
                base = ".".join(here[:len(here) - node.level + 1] + ([base] if base else []))
            targets = [f"{base}.{a.name}" for a in node.names] + [base]
        else:
            continue
        for t in targets:
            while t and t not in modules:
                t = t.rpartition(".")[0]
            if t and t != name and not name.startswith(t + "."):
                out.add(t)
    return out


def test_dependencies_point_one_way():
    modules = _modules()
    for name, path in modules.items():
        deps = _imports(path, name, modules)
        if name.startswith("onboard"):
            assert not any(d.startswith(("sim_vehicle", "gcs")) for d in deps), f"{name} imports {deps}"
        if name.startswith("gcs"):
            assert not any(d.startswith("sim_vehicle") for d in deps), f"{name} imports {deps}"


def test_no_import_cycles():
    modules = _modules()
    graph = {name: _imports(path, name, modules) for name, path in modules.items()}
    # Tarjan's strongly connected components: a component of two or more modules is a cycle.
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v, counter=[0]):
        index[v] = low[v] = counter[0]
        counter[0] += 1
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
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert cycles == []


@pytest.mark.parametrize("part", CLOCK_FREE)
def test_clock_free_core_reads_no_wall_clock(part):
    paths = [ROOT / part] if part.endswith(".py") else sorted((ROOT / part).rglob("*.py"))
    assert paths
    found = []
    for path in paths:
        for i, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if WALL_CLOCK.search(code):
                found.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert found == []
