"""docker-compose.yml run as local processes: its real commands, environment and healthchecks.

Each service's ``command`` starts with the image's ENV plus the service's ``environment``, as in
its container. What only Docker provides is stood in for: ``visionmesh router`` on a free port
plays the ``zenoh`` service (the host name ``zenoh`` is 127.0.0.1, its port 7447 that free
port), a published port is a free local port, and a volume is a local folder (``assets``: the
real test assets, since the image's build-time download is not here).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import time
from pathlib import Path

from tests.deploy import REPO, environment, image_env, load_compose, mounts, services
from tests.harness import Mesh, Proc, free_port, visionmesh
from tests.helpers_up import wait_tracked

ROUTER_SERVICE, ROUTER_PORT = "zenoh", 7447


def _duration_s(text: str) -> float:
    units = {"ms": 1e-3, "s": 1, "m": 60, "h": 3600}
    return sum(float(n) * units[u] for n, u in re.findall(r"([\d.]+)(ms|s|m|h)", text))


class LocalDeployment:
    """How the compose file's names translate to this machine."""

    def __init__(self, mesh: Mesh, volumes: dict[str, Path]):
        self.mesh = mesh
        self.volumes = volumes
        self.published: dict[int, int] = {}

    def publish(self, svc: dict) -> None:
        for spec in svc.get("ports") or []:
            container = int(str(spec).split(":")[-1].split("/")[0])
            self.published[container] = free_port()

    def rewrite(self, value: str, svc: dict) -> str:
        value = re.sub(rf"(?<=/){ROUTER_SERVICE}:{ROUTER_PORT}\b", f"127.0.0.1:{self.mesh.port}", value)
        for container, local in self.published.items():
            value = re.sub(rf"^(0\.0\.0\.0|\[::\])?:{container}$", f"127.0.0.1:{local}", value)
        for source, target in mounts(svc):
            if value == target or value.startswith(target + "/"):
                value = str(self.volumes[source]) + value[len(target) :]
        return value

    def env(self, svc: dict) -> dict[str, str]:
        return {k: self.rewrite(v, svc) for k, v in {**image_env(), **environment(svc)}.items()}


def test_compose_services_run_as_processes(mesh: Mesh, shared_data: Path, tmp_path: Path):
    compose = load_compose()  # defaults only: what a bare `docker compose up` gets
    to_start = {name: svc for name, svc in services(compose).items() if name != ROUTER_SERVICE}
    assert set(to_start) == {"camera", "detector", "tracker", "monitor"}
    volumes = {name: tmp_path / name for name in compose["volumes"]}
    volumes["assets"] = shared_data
    for path in volumes.values():
        path.mkdir(exist_ok=True)
    local = LocalDeployment(mesh, volumes)
    for svc in to_start.values():
        local.publish(svc)
    envs = {name: local.env(svc) for name, svc in to_start.items()}
    print(
        "local environment:",
        json.dumps({n: {k: v for k, v in e.items() if k.startswith("VISIONMESH_")} for n, e in envs.items()}),
    )

    procs = {}
    for name, svc in to_start.items():
        replicas = int(svc.get("deploy", {}).get("replicas", 1))
        for i in range(replicas):
            proc = Proc(f"{name}-{i}", visionmesh(*svc["command"]), tmp_path, envs[name])
            mesh.procs.append(proc)
            procs.setdefault(name, []).append(proc)
    for name, plist in procs.items():
        for proc in plist:
            mesh.wait_ready(name, "*", timeout=60, proc=proc)

    cam = wait_tracked(f"http://127.0.0.1:{local.published[8080]}", 20, 45)
    logs = "\n".join(f"--- {p.name}\n{p.log()[-1500:]}" for p in mesh.procs)
    stages = cam.get("stages", {})
    print("monitor /api/stats cam0:", json.dumps({k: cam.get(k) for k in ("stages", "latency_ms", "inference_ms")}))
    assert stages.get("tracks", {}).get("frames", 0) >= 20, f"no tracks through the monitor\n{logs}"
    assert stages["detections"]["frames"] > 0 and stages["frame"]["frames"] > 0

    for name, svc in to_start.items():
        test = svc["healthcheck"]["test"]
        assert test[:2] == ["CMD", "visionmesh"], f"{name}: healthcheck is not `visionmesh ...`: {test}"
        limit = _duration_s(svc["healthcheck"]["timeout"])
        started = time.monotonic()
        done = subprocess.run(
            visionmesh(*test[2:]),
            env={**os.environ, **envs[name]},
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=limit * 4,
        )
        took = time.monotonic() - started
        print(
            f"healthcheck {name}: {' '.join(test[1:])} -> exit {done.returncode} in {took:.2f} s"
            f" (compose timeout {limit:g} s): {done.stdout.strip()}"
        )
        assert done.returncode == 0, f"{name} healthcheck failed: {done.stdout}{done.stderr}"
    assert all(p.alive() for p in mesh.procs), logs
