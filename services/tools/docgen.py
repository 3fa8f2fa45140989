"""Regenerate the generated parts of the docs from the code that is their source of truth.

``python -m services.tools.docgen`` rewrites docs/configuration.md and the field tables in
docs/protocol.md (between the GENERATED markers); ``--check`` fails if either is stale.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shared import messages as m
from shared import registry
from shared.settings import CommonSettings, reference

DOCS = Path(__file__).resolve().parents[2] / "docs"
BEGIN, END = "<!-- GENERATED: message fields -->", "<!-- END GENERATED -->"


def _settings_classes():
    """(title, settings class, skip the common rows) per command with settings of its own, from
    the registry: ``up`` first, then what every service shares, then each service."""
    own = [e for e in registry.ENTRIES if e.settings and e.settings != registry.COMMON]
    out = [("visionmesh up", registry.settings_class("up"), False), ("every service", CommonSettings, False)]
    return out + [(f"visionmesh {e.name}", registry.settings_class(e.name), True) for e in own if e.name != "up"]


SETTINGS_FILE_MD = """## The settings file

One TOML file configures the whole pipeline, for `visionmesh up` and for each service run alone:

```toml
log_level = "warning"        # top level: every service that has this setting
prefix = "site"

[up]                         # visionmesh up's own settings
flow = "lossless"
loop = false

[camera]                     # every camera
resize = "640x360"

[detector]
classes = ["person", "car"]

[[cameras]]                  # up: one camera per entry (its [camera] settings, then these)
camera_id = "front"          # default cam0, cam1... by position
source = "rtsp://10.0.0.5/stream"

[[cameras]]
source = "videos/side.mp4"
```

- **Top-level keys** apply to every service that has a setting of that name: `prefix` and
  `log_level` reach all of them, `resize` only the cameras. A top-level key that no service has
  is an error.
- **A table** (`[up]`, `[camera]`, `[detector]`, `[tracker]`, `[monitor]`, `[motion]`, `[ros2]`,
  `[foxglove]`, `[record]`, `[play]`, `[mqtt]`, `[router]`, `[tools]`) holds the settings of that one
  command and overrides the top level for it. A key that command does not have is an error.
- **`[[cameras]]`** entries are camera tables: `up` starts one camera per entry (its id from
  `camera_id`, else `cam<i>`; its source from `source`, else the demo video), each reading
  `[camera]` and then its own entry. With `[[cameras]]` in the file, `--source` is not used.
  Without it, `up --source A --source B` starts cameras `cam0`, `cam1`... (one `--source`: the
  camera is `--camera-id`, default `cam0`).
- Every unknown table and key is reported at once, each line naming the file, the table and the
  key (`vm.toml: [tracker]: unknown key 'resize'`), with exit status 2.
- `up` reads the file for every child it starts, each with its own table, and hands each child
  its settings as one checked object (`VISIONMESH_SETTINGS_OBJECT`, JSON), which the child
  decodes instead of parsing flags again. What `up` itself sets on a child wins over the file
  for that child: the Zenoh endpoints, `--instance`,
  `--prefix`, `--log-level`, and for cameras `--source` and `--camera-id` (`[camera]`'s own
  where `up`'s are left at their defaults), `--flow`, `--loop` (and `--fps`, `--max-frames`
  when given), for detectors `--flow`, `--workers`, `--threads`
  (and `--model`, `--score`, `--classes` when given); then each `--<service>-args`.
- Before any child starts, `up` checks everything and reports every problem at once (exit 2):
  the file's keys, each child's flags as that service would parse them, every asset (a cached
  model or video with another sha256 names both hashes and the fix), every file, folder or
  recording source, and the model (with `--classes`). Live sources (streams, webcams, `ros2:`)
  are not opened by `up`: the camera opens them once, and one that is offline at start is
  retried with backoff, as a later drop is. A missing file is fatal.
- A taken `--http` port makes the monitor serve on a free one, and say so; `up` prints the page's
  address once the cameras start.
"""


SUPERVISION_MD = """## How `up` supervises and stops its children

- `up` runs its pre-flight checks in a child process and keeps none of what they load (the
  model, OpenCV): it holds about 40 MB while the pipeline runs.
- A child that crashes restarts with backoff. `up` gives up on it (and exits 1) after 5 restarts
  within 60 s, or after 5 failed starts in a row however far apart: a start has failed unless
  the child was up (its Status past `starting`) for 30 s.
- Ctrl-C or SIGTERM stops every child within 5 s: SIGTERM to the cameras and detectors, then the
  tracker, then the rest, and SIGKILL for whatever is still running after 3.5 s. A second
  signal kills every child at once. A signal during the pre-flight checks ends them there.
- Each child gets its settings as one JSON object in `VISIONMESH_SETTINGS_OBJECT`, made by the
  pre-flight checks; its command line shows the same settings as flags, for `ps`.
- On a terminal the status is a block at the bottom, one line per camera, redrawn in place, with
  the children's log lines above it; a service still starting shows as `starting: <what it
  does>` there, in `visionmesh list` and in `visionmesh health` (exit 1: not healthy yet).
"""


def configuration_md() -> str:
    common = {row[0] for row in reference(CommonSettings)}
    out = [
        "# Configuration reference",
        "",
        "Generated from the settings Structs (`python -m services.tools.docgen`). Every setting is a",
        "flag, a `VISIONMESH_<NAME>` environment variable and a key of the TOML file given by",
        "`--settings FILE` (or `VISIONMESH_SETTINGS`). Flags win over the environment, which wins",
        "over the file, which wins over the defaults. List values are comma-separated in the",
        "environment.",
        "",
        SETTINGS_FILE_MD,
        SUPERVISION_MD,
    ]
    for title, cls, skip_common in _settings_classes():
        out += [f"## {title}", "", "| flag | environment | default | meaning |", "|---|---|---|---|"]
        for flag, env, default, desc in reference(cls):
            if skip_common and flag in common:
                continue
            shown = f"{'-m/' if flag == '--mode' and cls is CommonSettings else ''}{flag}"
            out.append(f"| `{shown}` | `{env}` | `{default}` | {desc.replace('|', '/')} |")
        out.append("")
    return "\n".join(out)


def _type_of(prop: dict) -> str:
    if "$ref" in prop:
        return prop["$ref"].rsplit("/", 1)[-1]
    if "enum" in prop:
        return " \\| ".join(f"`{v}`" for v in prop["enum"])
    if "anyOf" in prop:
        return " or ".join(_type_of(p) for p in prop["anyOf"])
    t = prop.get("type", "any")
    if t == "array":
        return f"array of {_type_of(prop.get('items', {}))}"
    if t == "string" and prop.get("contentEncoding") == "base64":
        return "bytes (MessagePack bin)"
    if t == "object" and "additionalProperties" in prop:
        return f"map of {_type_of(prop['additionalProperties'])}"
    return t


def _limits(prop: dict) -> str:
    """The schema's bounds on a field: numbers, sizes, and the pattern of a string (or map key)."""
    prop = {**prop, **{f"key {k}": v for k, v in prop.get("propertyNames", {}).items()}}
    out = [
        f"{k} {prop[k]}"
        for k in ("minimum", "maximum", "minItems", "maxItems", "maxLength", "maxProperties", "key maxLength")
        if k in prop
    ]
    out += [f"{k} `{prop[k]}`".replace("|", "\\|") for k in ("pattern", "key pattern") if k in prop]
    return ", ".join(out)


def fields_md() -> str:
    schema = m.json_schema()["$defs"]
    out = []
    for name, d in schema.items():
        enc = d.get("x-visionmesh-encoding")
        out += [f"### {name}", "", (d.get("description") or "").replace("\n", " "), ""]
        if enc:
            out += [f"Encoding: `{enc}`", ""]
        out += ["| field | type | required | limits | meaning |", "|---|---|---|---|---|"]
        required = set(d.get("required", []))
        for field, prop in d.get("properties", {}).items():
            limits = _limits(prop)
            default = f" (default `{prop['default']!r}`)" if "default" in prop else ""
            out.append(
                f"| `{field}` | {_type_of(prop)} | {'yes' if field in required else 'no'} |"
                f" {limits} | {prop.get('description', '').replace(chr(10), ' ')}{default} |"
            )
        out.append("")
    return "\n".join(out)


def protocol_md(current: str) -> str:
    head, _, rest = current.partition(BEGIN)
    _, _, tail = rest.partition(END)
    return f"{head}{BEGIN}\n\n{fields_md()}\n{END}{tail}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--check", action="store_true", help="fail if the docs are stale")
    args = parser.parse_args(argv)
    targets = {DOCS / "configuration.md": configuration_md() + "\n"}
    protocol = DOCS / "protocol.md"
    targets[protocol] = protocol_md(protocol.read_text())
    stale = [p for p, text in targets.items() if not p.exists() or p.read_text() != text]
    if args.check:
        for p in stale:
            print(f"stale: {p} (run python -m services.tools.docgen)", file=sys.stderr)
        return 1 if stale else 0
    for p in stale:
        p.write_text(targets[p])
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
