"""docs/architecture.md against the code (#25): the paths it names exist, it names every package
under services/ and every registered command, and its floors are the ones the layer test
enforces."""

from __future__ import annotations

import re
from functools import cache
from pathlib import Path

from shared import registry
from tests.unit.test_layers import LAYERS

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "architecture.md"
CODE_SPANS = re.compile(r"`([^`\n]+)`")
FLOORS = re.compile(r"<!-- floors[^>]*-->(.*?)<!-- /floors -->", re.DOTALL)


@cache
def text() -> str:
    return DOC.read_text()


def spans() -> list[str]:
    return CODE_SPANS.findall(text())


def named_paths() -> list[str]:
    """Code spans that are a path: a ``.py`` file or a folder ending in ``/``."""
    return [s for s in spans() if re.fullmatch(r"[\w./-]+(\.py|/)", s)]


def test_every_path_it_names_exists():
    paths = named_paths()
    assert len(paths) > 50, paths  # the pattern still finds the doc's paths
    missing = []
    for p in paths:
        if "/" in p:
            ok = (ROOT / p).exists() and ((ROOT / p).is_dir() if p.endswith("/") else (ROOT / p).is_file())
        else:  # a bare file name: some file of the project has it
            ok = any(ROOT.glob(f"services/**/{p}")) or any(ROOT.glob(f"shared/**/{p}"))
        if not ok:
            missing.append(p)
    assert not missing, f"docs/architecture.md names paths that do not exist: {missing}"


def test_every_service_package_is_named():
    packages = sorted(p.parent.name for p in (ROOT / "services").glob("*/__init__.py"))
    assert packages, "no packages under services/"
    named = set(spans())
    missing = [p for p in packages if f"services/{p}/" not in named]
    assert not missing, f"packages under services/ that docs/architecture.md does not name: {missing}"


def test_every_registry_command_is_named():
    named = set(spans())
    missing = [e.name for e in registry.ENTRIES if e.name not in named]
    assert not missing, f"commands of shared/registry.py that docs/architecture.md does not name: {missing}"


def doc_floors() -> list[set[str]]:
    found = FLOORS.search(text())
    assert found, "docs/architecture.md has no floors table between its markers"
    floors: list[set[str]] = []
    for row in found.group(1).splitlines():
        cells = [c.strip() for c in row.strip().strip("|").split("|")]
        if len(cells) == 2 and cells[0].isdigit():
            assert int(cells[0]) == len(floors), f"floors out of order at {row!r}"
            floors.append(set(CODE_SPANS.findall(cells[1])))
    return floors


def test_its_floors_are_the_layer_tests():
    assert doc_floors() == LAYERS
