"""The layout shows the layers: measured from the code's own imports (every ``import`` and
``from ... import``, lazy ones in functions included), at most 6 layers, no upward import and no
import cycle, between modules or between packages."""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ROOTS = ("shared", "services")

LAYERS: list[set[str]] = [
    {"shared"},
    {"services.zones", "services.ros2.wire", "services.ros2.node"},
    {"services.sources"},
    {
        "services.camera",
        "services.detector",
        "services.motion",
        "services.tracker",
        "services.mot",
        "services.monitor",
        "services.recorder",
        "services.ros2",
        "services.mqtt",
        "services.router",
        "services.track",
    },
    {"services.tools", "services.up"},
    {"services.cli", "services.__main__"},
]
"""Each package's floor; a module may import its own floor's packages or lower ones only
(``services.ros2.wire`` and ``node`` are rmw_zenoh's wire format and node, a library the ROS 2
source uses too)."""
SIBLINGS_OK: set[tuple[str, str]] = {
    ("services.__main__", "services.cli"),
    ("services.ros2.node", "services.ros2.wire"),
    ("services.tracker", "services.zones"),
    ("services.mot", "services.tracker"),
    ("services.track", "services.tracker"),
    ("services.track", "services.detector"),
    ("services.recorder", "services.ros2"),
    ("services.ros2", "services.recorder"),
}
"""Imports within one floor that are part of the design: the tracker runs the zones, the MOT
runner and ``track`` run the tracker's core (and ``track`` the detector's), and the recorder and
the ROS 2 bridge share the ROS message conversion."""


@cache
def modules() -> dict[str, Path]:
    out = {}
    for root in ROOTS:
        for path in sorted((REPO / root).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            if name not in ROOTS or name == "shared":  # services/__init__.py is empty: no floor
                out[name] = path
    return out


def _main_guard(node: ast.stmt) -> bool:
    """``if __name__ == "__main__":``: a script's entry glue, not what the module depends on."""
    test = getattr(node, "test", None)
    return (
        isinstance(node, ast.If)
        and isinstance(test, ast.Compare)
        and isinstance(test.left, ast.Name)
        and test.left.id == "__name__"
    )


@cache
def imports(path: Path) -> set[str]:
    found = set()
    tree = ast.parse(path.read_text())
    tree.body = [stmt for stmt in tree.body if not _main_guard(stmt)]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            submodules = {f"{node.module}.{a.name}" for a in node.names} & set(modules())
            # ``from pkg import module`` depends on the module, not on the package's __init__
            found |= submodules or {node.module}
    return {n for n in found if n.split(".")[0] in ROOTS}


def graph() -> dict[str, set[str]]:
    mods = modules()
    return {name: {t for t in imports(path) if t in mods and t != name} for name, path in mods.items()}


def floor(module: str) -> tuple[int, str]:
    best = (-1, "")
    for i, packages in enumerate(LAYERS):
        for package in packages:
            if (module == package or module.startswith(package + ".")) and len(package) > len(best[1]):
                best = (i, package)
    assert best[0] >= 0, f"{module} is on no floor: add its package to LAYERS"
    return best


def test_no_module_imports_upwards_or_sideways():
    wrong = []
    for source, targets in graph().items():
        (low, mine) = floor(source)
        for target in targets:
            (high, theirs) = floor(target)
            if high > low or (high == low and mine != theirs and (mine, theirs) not in SIBLINGS_OK):
                wrong.append(f"{source} -> {target}")
    assert not wrong, "imports against the layers:\n" + "\n".join(sorted(wrong))


def test_at_most_six_floors():
    assert len(LAYERS) <= 6


def test_no_import_cycle():
    g = graph()
    cycles, state = [], {}

    def visit(node: str, path: list[str]) -> None:
        state[node] = "open"
        for nxt in sorted(g[node]):
            if state.get(nxt) == "open":
                cycles.append(" -> ".join([*path[path.index(nxt) :], nxt]))
            elif nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = "done"

    for node in sorted(g):
        if node not in state:
            visit(node, [node])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_every_package_has_a_floor():
    for name in modules():
        floor(name)
