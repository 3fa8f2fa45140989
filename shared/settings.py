"""Settings: one msgspec Struct per service, filled from defaults < TOML < env < CLI flags.

The Struct is the single source of truth: its fields become the CLI flags (with the help text of
their ``Meta(description=...)``), the ``VISIONMESH_<FIELD>`` environment variables and the TOML
keys, and msgspec validates the merged result. Any problem is one line naming the field.
"""

from __future__ import annotations

import argparse
import math
import os
import tomllib
import typing
from pathlib import Path
from typing import Annotated, Any, Literal, get_args, get_origin

import msgspec
from msgspec import Meta

from shared import registry

ENV_PREFIX = "VISIONMESH_"


class UsageError(Exception):
    """Bad flag, setting, model or source: one line on stderr, exit code 2, no traceback."""


SHORT_FLAGS = {"connect": "-e", "listen": "-l", "zenoh_mode": "-m", "config": "-c"}


class CommonSettings(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Options every service shares: key prefix and the Zenoh session."""

    prefix: Annotated[str, Meta(description="key-expression prefix; deployments with different prefixes never mix")] = (
        "vm"
    )
    instance: Annotated[str, Meta(description="instance name of this service (default: <service>-<host>-<pid>)")] = ""
    connect: Annotated[list[str], Meta(description="Zenoh endpoints to connect to, e.g. tcp/127.0.0.1:7447")] = []
    listen: Annotated[list[str], Meta(description="Zenoh endpoints to listen on, e.g. tcp/127.0.0.1:7447")] = []
    zenoh_mode: Annotated[Literal["peer", "client", "router"], Meta(description="Zenoh session mode")] = "peer"
    config: Annotated[str, Meta(description="Zenoh configuration file (JSON5), applied before the other flags")] = ""
    multicast_scouting: Annotated[
        bool | None,
        Meta(description="Zenoh multicast scouting (default: off, unless --public or a --config file says otherwise)"),
    ] = None
    public: Annotated[
        bool,
        Meta(
            description="Zenoh's own defaults: listen on every interface and scout by multicast"
            " (default: loopback, plus the address that reaches a --connect host)"
        ),
    ] = False
    cfg: Annotated[list[str], Meta(description="raw Zenoh config entries KEY:VALUE (VALUE is JSON5), repeatable")] = []
    shm: Annotated[bool, Meta(description="Zenoh shared memory between processes on one host")] = True
    tls_root_ca: Annotated[str, Meta(description="CA certificate (PEM) that signs the peers' certificates")] = ""
    tls_cert: Annotated[str, Meta(description="this service's TLS certificate (PEM), for mutual TLS")] = ""
    tls_key: Annotated[str, Meta(description="this service's TLS private key (PEM), for mutual TLS")] = ""
    max_payload_mb: Annotated[float, Meta(description="reject incoming messages larger than this", gt=0)] = 32.0
    log_level: Annotated[Literal["debug", "info", "warning", "error"], Meta(description="log level")] = "info"


def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls, include_extras=True)


def _unwrap(tp):
    """(base type, description) of an Annotated field type."""
    desc = ""
    if get_origin(tp) is Annotated:
        base, *extras = get_args(tp)
        for extra in extras:
            if isinstance(extra, Meta) and extra.description:
                desc = extra.description
        tp = base
    return tp, desc


def _is_list(tp) -> bool:
    """A list setting, or one that takes one value or several (``list[str] | str``)."""
    return get_origin(tp) is list or any(get_origin(a) is list for a in get_args(tp))


def _flag(name: str) -> str:
    return "--" + ("mode" if name == "zenoh_mode" else name).replace("_", "-")


class _Parser(argparse.ArgumentParser):
    """argparse with the house error style: one line, exit code 2."""

    def error(self, message: str):
        raise UsageError(message)


def new_parser(prog: str, description: str) -> argparse.ArgumentParser:
    # Each flag's help already says its default once (add_flags); argparse's
    # ArgumentDefaultsHelpFormatter would add a second "(default: None)".
    return _Parser(prog=prog, description=description)


def add_flags(parser: argparse.ArgumentParser, cls, skip: tuple[str, ...] = ()) -> None:
    """One flag per settings field. Flags default to None so only given ones override."""
    parser.add_argument("--settings", metavar="FILE.toml", help=f"settings file (TOML); also ${ENV_PREFIX}SETTINGS")
    for field in msgspec.structs.fields(cls):
        if field.name in skip:
            continue
        tp, desc = _unwrap(_hints(cls)[field.name])
        names = [_flag(field.name)]
        if field.name in SHORT_FLAGS:
            names.insert(0, SHORT_FLAGS[field.name])
        default = (
            field.default
            if field.default is not msgspec.NODEFAULT
            else (field.default_factory() if field.default_factory is not msgspec.NODEFAULT else None)
        )
        help_text = f"{desc} (default: {default!r}; env {ENV_PREFIX}{field.name.upper()})"
        help_text = help_text.replace("%", "%%")
        kwargs: dict[str, Any] = {"dest": field.name, "default": None, "help": help_text}
        if tp is bool or set(get_args(tp)) == {bool, type(None)}:
            parser.add_argument(*names, action=argparse.BooleanOptionalAction, **kwargs)
        elif _is_list(tp):
            parser.add_argument(*names, action="append", metavar="VALUE", **kwargs)
        elif get_origin(tp) is Literal:
            parser.add_argument(*names, choices=[str(a) for a in get_args(tp)], **kwargs)
        else:
            parser.add_argument(*names, metavar=field.name.upper(), **kwargs)


def _split_list(values) -> list[str]:
    out: list[str] = []
    for value in values if isinstance(values, list) else [values]:
        out.extend(v.strip() for v in str(value).split(",") if v.strip())
    return out


def _from_env(cls, env) -> dict[str, Any]:
    out: dict[str, Any] = {}
    hints = _hints(cls)
    for field in msgspec.structs.fields(cls):
        raw = env.get(ENV_PREFIX + field.name.upper())
        if raw is None:
            continue
        tp, _ = _unwrap(hints[field.name])
        out[field.name] = _split_list(raw) if _is_list(tp) else raw
    return out


TABLES: dict[str, tuple[str, str]] = registry.tables()
"""The tables a settings file may hold, and the settings class that each one's keys belong to.
``[[cameras]]`` is an array of camera tables: ``up`` starts one camera per entry."""
CAMERAS_ENTRY_ENV = ENV_PREFIX + "SETTINGS_CAMERA"
"""Set by ``up`` on each camera child: the index of its ``[[cameras]]`` entry."""


def read_toml(path: str) -> dict[str, Any]:
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UsageError(f"settings file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read settings file {path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"malformed TOML in {path}: {exc}") from None


SHARED_TABLES = ("zones", "lines", "ground")
"""Top-level arrays of tables (``[[zones]]``, ``[[lines]]``, ``[[ground]]``) handed whole to every
settings class that declares a field of that name (the tracker's, the monitor's): one settings
file declares them once, for ``up`` and for each service run alone."""


def _table_fields(table: str) -> set[str] | None:
    """The keys of ``table``; None when its command cannot be imported here (an optional
    dependency missing), so that its keys are not checked rather than all refused."""
    try:
        cls = registry.settings_class(table)
    except ImportError:
        return None
    return {f.name for f in msgspec.structs.fields(cls)}


def check_file(path: str, data: dict[str, Any] | None = None) -> list[str]:
    """Every unknown table and key of settings file ``path``, one line each (file, table, key).

    A top-level key must be a setting of at least one table; a table's keys, of that table."""
    data = read_toml(path) if data is None else data
    problems: list[str] = []
    fields = {table: _table_fields(table) for table in TABLES}
    unchecked = {table for table, names in fields.items() if names is None}
    everyone = set().union(*(names for names in fields.values() if names is not None))
    for key, value in data.items():
        if key in TABLES:
            if key == "cameras" and not isinstance(value, list):
                problems.append(f"{path}: cameras must be an array of tables ([[cameras]])")
                continue
            entries = value if key == "cameras" else [value]
            for i, entry in enumerate(entries):
                where = f"[[cameras]] #{i + 1}" if key == "cameras" else f"[{key}]"
                if not isinstance(entry, dict):
                    problems.append(f"{path}: {where} must be a table")
                    continue
                known = fields[key]
                if known is not None:
                    problems += [f"{path}: {where}: unknown key {k!r}" for k in entry if k not in known]
        elif key in SHARED_TABLES and not _is_table_array(value):
            problems.append(f"{path}: {key} must be an array of tables ([[{key}]])")
        elif isinstance(value, dict):
            problems.append(f"{path}: unknown table [{key}] (tables: {', '.join(TABLES)})")
        elif key not in everyone and not unchecked:
            problems.append(f"{path}: top level: unknown key {key!r} (no service has this setting)")
    return problems


def _is_table_array(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(v, dict) for v in value)


def _from_toml(path: str, section: str, names: set[str], env, check: bool) -> dict[str, Any]:
    data = read_toml(path)
    problems = check_file(path, data) if check and section in TABLES else []
    if problems:
        raise UsageError("\n".join(problems))
    # Top-level keys apply to every service that has the setting; its [section] table overrides
    # them for that service, and for a camera of ``up``, its [[cameras]] entry overrides both.
    # So do the shared arrays of tables (SHARED_TABLES): [[zones]] for the tracker and the monitor.
    merged = {k: v for k, v in data.items() if k in names and k not in TABLES}
    for key in SHARED_TABLES:
        if key in merged and not _is_table_array(merged[key]):
            raise UsageError(f"{path}: {key} must be an array of tables ([[{key}]])")
    merged.update(data.get(section, {}))
    entry = env.get(CAMERAS_ENTRY_ENV)
    entries = data.get("cameras", [])
    ok = entry is not None and isinstance(entries, list) and int(entry) < len(entries)
    mine = entries[int(entry)] if ok else None
    if section == "camera" and isinstance(mine, dict):
        merged.update(mine)
    return merged


HANDED_ENV = ENV_PREFIX + "SETTINGS_OBJECT"
"""Set by ``up`` on each child: its settings, checked and merged by ``up``'s pre-flight, as one
JSON object ``{"table": ..., "settings": {...}}``. The child decodes it instead of its flags."""


class Handed(msgspec.Struct, forbid_unknown_fields=True):
    table: str
    settings: msgspec.Raw


def hand_over(table: str, settings: msgspec.Struct) -> str:
    """``settings`` for a child of ``table``, as the value of HANDED_ENV."""
    return msgspec.json.encode(Handed(table, msgspec.Raw(msgspec.json.encode(settings)))).decode()


def _handed(cls, section: str, env):
    """The settings ``up`` handed this process for ``section``, or None. Taken out of the
    environment once read, so that a process this one starts never mistakes them for its own."""
    raw = env.get(HANDED_ENV)
    if not raw:
        return None
    try:
        handed = msgspec.json.decode(raw, type=Handed)
        if handed.table != section:
            return None
        settings = msgspec.json.decode(handed.settings, type=cls)
    except msgspec.ValidationError as exc:
        raise UsageError(f"invalid setting ({HANDED_ENV}): {_describe(exc)}") from None
    except msgspec.DecodeError as exc:
        raise UsageError(f"{HANDED_ENV} is not a settings object: {exc}") from None
    if env is os.environ:
        os.environ.pop(HANDED_ENV, None)
    return settings


def load(cls, section: str, args: argparse.Namespace | None = None, env=None, check_file: bool = True):
    """Merge defaults < TOML < env < flags and validate into ``cls``. ``check_file=False``: the
    caller reports the settings file's unknown keys itself (``up``, with its other checks).

    A child of ``up`` gets its settings whole instead (HANDED_ENV), already merged and checked."""
    env = os.environ if env is None else env
    handed = _handed(cls, section, env)
    if handed is not None:
        return handed
    flags = {k: v for k, v in vars(args).items() if v is not None} if args is not None else {}
    merged: dict[str, Any] = {}
    names = {f.name for f in msgspec.structs.fields(cls)}
    toml_path = flags.pop("settings", None) or env.get(ENV_PREFIX + "SETTINGS")
    if toml_path:
        merged.update(_from_toml(toml_path, section, names, env, check_file))
    merged.update(_from_env(cls, env))
    hints = _hints(cls)
    for key, value in flags.items():
        if key in names:
            merged[key] = _split_list(value) if _is_list(_unwrap(hints[key])[0]) else value
    try:
        settings = msgspec.convert(merged, cls, strict=False)
    except msgspec.ValidationError as exc:
        raise UsageError(f"invalid setting: {_describe(exc)}") from None
    for field in msgspec.structs.fields(cls):  # "nan" and "inf" parse as floats: never a setting
        value = getattr(settings, field.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise UsageError(f"invalid setting {field.name}: {value} is not a finite number")
    return settings


def _describe(exc: msgspec.ValidationError) -> str:
    """'Expected `int`, got `str` - at `$.fps`' -> 'fps: Expected `int`, got `str`'."""
    text = str(exc)
    if " - at `$." in text:
        problem, _, where = text.rpartition(" - at `$.")
        return f"{where.rstrip('`')}: {problem}"
    if text.startswith("Object contains unknown field"):
        return "unknown setting " + text.split("`")[1]
    return text


def reference(cls) -> list[tuple[str, str, str, str]]:
    """(flag, env, default, description) rows for the README's configuration reference."""
    rows = []
    for field in msgspec.structs.fields(cls):
        _, desc = _unwrap(_hints(cls)[field.name])
        default = (
            field.default
            if field.default is not msgspec.NODEFAULT
            else (field.default_factory() if field.default_factory is not msgspec.NODEFAULT else "")
        )
        rows.append((_flag(field.name), ENV_PREFIX + field.name.upper(), repr(default), desc))
    return rows
