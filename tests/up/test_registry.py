"""shared/registry.py is the one list of the pipeline: checked against the packages, the
CLI, up, pre-flight, the settings tables, the docs generator and docker-compose.yml."""

from __future__ import annotations

import importlib
import importlib.util
from pathlib import Path

import msgspec
import yaml

from shared import registry

ROOT = Path(__file__).resolve().parents[2]


def test_every_name_once():
    assert len(registry.BY_NAME) == len(registry.ENTRIES)
    compose = [name for e in registry.ENTRIES for name in e.compose]
    assert len(set(compose)) == len(compose)


def test_every_entry_names_a_module_its_functions_and_its_settings():
    for e in registry.ENTRIES:
        assert importlib.util.find_spec(e.module) is not None, e.name
        if e.name == "bench":
            continue  # the benchmarks are not part of the installed package's imports
        module = importlib.import_module(e.module)
        assert callable(getattr(module, e.add_arguments)), e.name
        assert callable(getattr(module, e.run)), e.name
        if e.settings:
            cls = registry.settings_class(e.name if e.name in registry.tables() else registry.TOOLS_TABLE)
            assert issubclass(cls, msgspec.Struct), e.name


def test_the_cli_up_and_the_settings_tables_read_the_registry():
    from services import cli
    from services.up import launcher
    from shared import settings

    assert list(cli.COMMANDS) == [e.name for e in registry.ENTRIES]
    assert all(cli.COMMANDS[e.name] is e for e in registry.ENTRIES)
    assert launcher.MODULES == {
        "camera": "services.camera.service",
        "detector": "services.detector.service",
        "tracker": "services.tracker.service",
        "monitor": "services.monitor.service",
    }
    assert settings.TABLES == registry.tables()
    assert set(registry.tables()) == {
        *(e.name for e in registry.ENTRIES if e.settings and e.settings != registry.COMMON),
        "router",
        "cameras",
        "tools",
    }
    # every child up can start has settings of its own, which pre-flight checks
    for name in [*registry.up_services("core"), *registry.up_services("extra")]:
        assert name in launcher.SERVICE_FLAGS and name in registry.tables(), name


def test_the_docs_generator_documents_every_settings_class():
    from services.tools import docgen

    documented = {cls for _, cls, _ in docgen._settings_classes()}
    assert documented == {registry.settings_class(t) for t in registry.tables()}


def test_compose_runs_registered_commands_and_the_registry_names_them():
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"]
    ran: dict[str, set[str]] = {}
    for name, svc in compose.items():
        if svc.get("image", "").startswith("eclipse/zenoh"):
            continue  # the routers
        command = svc["command"][0]
        assert command in registry.BY_NAME, (name, command)
        ran.setdefault(command, set()).add(name)
    for e in registry.ENTRIES:
        assert set(e.compose) == ran.get(e.name, set()), e.name
