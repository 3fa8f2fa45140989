"""The ``visionmesh`` command: one entry point, a subcommand per service and tool.

Subcommand modules are imported only when chosen, so ``visionmesh camera`` never pays for
onnxruntime and ``visionmesh --help`` is instant.
"""

from __future__ import annotations

import difflib
import importlib
import json
import os
import sys

from shared import registry
from shared.service import setup_logging
from shared.settings import HANDED_ENV, UsageError, new_parser

Command = registry.Entry
COMMANDS: dict[str, Command] = dict(registry.BY_NAME)
"""Every subcommand, from the registry of the pipeline (shared/registry.py)."""


def _top_parser():
    parser = new_parser("visionmesh", "visionmesh: a real-time perception pipeline over Zenoh.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, command in COMMANDS.items():
        sub.add_parser(name, help=command.help, add_help=False)
    return parser


def handed_log_level() -> str | None:
    """The log level in the settings ``up`` handed this child (its flags are not given)."""
    raw = os.environ.get(HANDED_ENV)
    if not raw:
        return None
    try:
        level = json.loads(raw).get("settings", {}).get("log_level")
    except (ValueError, AttributeError):
        return None  # load() reports a malformed object in one line
    return level if isinstance(level, str) else None


def _unknown_command(name: str) -> str:
    close = difflib.get_close_matches(name, COMMANDS, n=1, cutoff=0.6)
    if close:
        return f"unknown command {name!r}: did you mean {close[0]!r}? (visionmesh --help lists them all)"
    return f"unknown command {name!r} (choose from {', '.join(COMMANDS)})"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        _top_parser().print_help()
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    prog = f"visionmesh {name}"
    from shared.zsession import init_logging  # zenoh: not for --help

    init_logging()
    try:
        if name not in COMMANDS:
            raise UsageError(_unknown_command(name))
        command = COMMANDS[name]
        module = importlib.import_module(command.module)
        parser = new_parser(prog, command.help)
        getattr(module, command.add_arguments)(parser)
        args = parser.parse_args(rest)
        setup_logging(getattr(args, "log_level", None) or handed_log_level() or "info")
        return int(getattr(module, command.run)(args) or 0)
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `visionmesh echo ... | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
