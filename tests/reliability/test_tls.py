"""TLS with mutual authentication between services and the router, on loopback.

A CA made in the test signs the router's, an authorised camera's and the test's own
certificates; a second CA signs a rogue one. Only holders of a certificate from the first CA
get a link to the router: the others publish into the void.
"""

from __future__ import annotations

import time

import psutil
import pytest
import zenoh

from shared import messages as m
from shared.procs import wait_for
from shared.settings import CommonSettings
from shared.zsession import build_config
from tests.harness import REPO, Proc, client_config, free_port, visionmesh
from tests.reliability.certs import Pair, have_openssl, make_ca, make_leaf


def tls_flags(ca: Pair | None, own: Pair | None) -> list[str]:
    flags = ["--tls-root-ca", str(ca.cert)] if ca else []
    return flags + (["--tls-cert", str(own.cert), "--tls-key", str(own.key)] if own else [])


class TlsMesh:
    """A router that listens on TLS only, and the test's own session, whose certificate's
    common name is ``session_cn``."""

    def __init__(self, tmp, router_args: tuple[str, ...] = (), session_cn: str = "test"):
        self.tmp = tmp
        self.ca = make_ca(tmp / "pki", "visionmesh-ca")
        self.other_ca = make_ca(tmp / "pki", "other-ca")
        self.router_pair, self.camera_pair = self.leaf("router"), self.leaf("camera")
        self.test_pair = self.leaf(session_cn)
        self.rogue_pair = make_leaf(self.other_ca, tmp / "pki", "rogue")
        self.port = free_port()
        self.endpoint = f"tls/localhost:{self.port}"
        self.procs: list[Proc] = []
        self.router = self.start(
            "router",
            "router",
            "-l",
            f"tls/127.0.0.1:{self.port}",
            *tls_flags(self.ca, self.router_pair),
            *router_args,
            connect=False,
        )
        self.session = self.open(self.test_pair)

    def leaf(self, common_name: str) -> Pair:
        return make_leaf(self.ca, self.tmp / "pki", common_name)

    def start(self, name: str, *args: str, connect: bool = True) -> Proc:
        argv = visionmesh(*args, "--no-multicast-scouting", *(["-e", self.endpoint] if connect else []))
        proc = Proc(name, argv, self.tmp)
        self.procs.append(proc)
        return proc

    def open(self, own: Pair) -> zenoh.Session:
        # Through the same helper as every service: the TLS keys it writes are the ones used.
        conf = build_config(
            CommonSettings(
                zenoh_mode="client",
                connect=[self.endpoint],
                multicast_scouting=False,
                tls_root_ca=str(self.ca.cert),
                tls_cert=str(own.cert),
                tls_key=str(own.key),
            )
        )
        deadline = time.monotonic() + 20
        while True:
            try:
                return zenoh.open(conf)
            except Exception:
                if time.monotonic() > deadline or not self.router.alive():
                    raise AssertionError(f"no TLS session to the router:\n{self.router.log()[-2000:]}") from None
                time.sleep(0.2)

    def tokens(self, service: str = "*") -> list[str]:
        return sorted(
            str(r.ok.key_expr) for r in self.session.liveliness().get(f"vm/svc/{service}/*", timeout=1.0) if r.ok
        )

    def close(self) -> None:
        for proc in reversed(self.procs):
            proc.stop()
        self.session.close()


@pytest.fixture
def tls_mesh(tmp_path):
    if not have_openssl():
        pytest.skip("needs the openssl command to make certificates")
    mesh = TlsMesh(tmp_path)
    try:
        yield mesh
    finally:
        mesh.close()


def test_only_certified_services_reach_the_router(tls_mesh):
    mesh = tls_mesh
    frames = mesh.session.declare_subscriber("vm/*/frame", zenoh.handlers.FifoChannel(256))
    camera = ("camera", "--source", "synthetic:64x48", "--fps", "10")
    good = mesh.start("cam0", *camera, "--camera-id", "cam0", *tls_flags(mesh.ca, mesh.camera_pair))
    rogue = mesh.start("rogue", *camera, "--camera-id", "rogue", *tls_flags(mesh.ca, mesh.rogue_pair))
    anon = mesh.start("anon", *camera, "--camera-id", "anon", *tls_flags(mesh.ca, None))
    seen: dict[str, int] = {}
    deadline = time.monotonic() + 30
    first = None
    while time.monotonic() < deadline and (first is None or time.monotonic() - first < 3.0):
        sample = frames.try_recv()
        if sample is None:
            time.sleep(0.01)
            continue
        frame = m.decode(sample.payload.to_bytes(), m.Frame, str(sample.encoding))
        seen[frame.camera_id] = seen.get(frame.camera_id, 0) + 1
        first = first or time.monotonic()
    tokens = mesh.tokens("camera")
    print(
        f"TLS: frames seen per camera over 3 s {seen}; camera tokens {tokens};"
        f" rogue alive {rogue.alive()}, anonymous alive {anon.alive()}"
    )
    assert seen.get("cam0", 0) >= 10, (seen, good.log()[-2000:])
    assert set(seen) == {"cam0"}, seen
    assert tokens == ["vm/svc/camera/cam0"], tokens
    # A peer's default listener is plain TCP: none may be open beside the TLS link.
    ports = [
        c.laddr.port for c in psutil.Process(good.pid).net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN
    ]
    leaked = {port: plain_frames(port, frames) for port in ports}
    print(f"TLS: the camera listens on {ports}; frames over plain TCP {leaked}")
    assert not any(leaked.values()), leaked


def plain_frames(port: int, certified, frames: int = 15) -> int:
    """Frames a plain-TCP peer gets from whatever listens on ``port`` while ``certified`` (a
    subscriber over TLS) gets ``frames`` more: time enough for a leak to show."""
    try:
        session = zenoh.open(client_config(f"tcp/127.0.0.1:{port}", "peer"))
    except Exception:
        return 0
    with session:
        sub = session.declare_subscriber("vm/*/frame", zenoh.handlers.FifoChannel(64))
        plain, over_tls = [0], [0]
        while certified.try_recv() is not None:  # only frames sent from now on count
            pass

        def leaked_or_enough_sent() -> bool:
            while sub.try_recv() is not None:
                plain[0] += 1
            while certified.try_recv() is not None:
                over_tls[0] += 1
            return plain[0] > 0 or over_tls[0] >= frames

        assert wait_for(leaked_or_enough_sent, 20, step=0.02), "the certified camera stopped sending"
        return plain[0]


@pytest.mark.parametrize("who", ["rogue", "anonymous"])
def test_a_client_without_a_valid_certificate_is_refused(tls_mesh, who):
    mesh = tls_mesh
    own = mesh.rogue_pair if who == "rogue" else None
    proc = mesh.start(who, "camera", "--source", "synthetic:64x48", "-m", "client", *tls_flags(mesh.ca, own))
    assert proc.wait(30) == 2, proc.log()[-2000:]
    lines = proc.log().strip().splitlines()
    print(f"TLS {who}: {lines}")
    assert len(lines) == 1 and lines[0].startswith("visionmesh camera: error: cannot open Zenoh session: "), lines


def test_stream_password_stays_out_of_status_and_logs(mesh):
    """What a camera reports (its Status, readable by anyone on the network) and logs masks
    the password of its stream URL, also when the stream fails."""
    from tests.reliability.mjpeg_server import MjpegServer

    server = MjpegServer(free_port())
    server.start()
    try:
        url = f"http://viewer:secret@127.0.0.1:{server.port}/stream.mjpg"
        cam = mesh.start("camera", "camera", "--source", url, "--reconnect-max-s", "1")
        mesh.wait_ready("camera", "cam0", proc=cam)
        shown = mesh.stats("camera", "cam0").info["source"]
        server.stop()  # the stream drops: the camera logs and reports the error
        wait = time.monotonic() + 20
        while "source error" not in cam.log() and time.monotonic() < wait:
            time.sleep(0.2)
        status = mesh.stats("camera", "cam0")
    finally:
        server.stop()
    log = cam.log()
    print(f"stream source in Status: {shown}; last error: {status.info.get('last_error')}")
    assert shown == f"http://viewer:***@127.0.0.1:{server.port}/stream.mjpg"
    assert "source error" in log, log[-2000:]
    assert "secret" not in log and "secret" not in str(status.info), log[-2000:]


def documented_acl(tmp) -> str:
    """The access-control example of docs/security.md, as printed there."""
    text = (REPO / "docs" / "security.md").read_text()
    block = text.split("```json5\n", 1)[1].split("```", 1)[0]
    path = tmp / "acl.json5"
    path.write_text(block)
    return str(path)


def test_documented_access_control_lets_only_cameras_publish_frames(tmp_path):
    if not have_openssl():
        pytest.skip("needs the openssl command to make certificates")
    mesh = TlsMesh(tmp_path, router_args=("-c", documented_acl(tmp_path)), session_cn="monitor")
    try:
        frames = mesh.session.declare_subscriber("vm/*/frame", zenoh.handlers.FifoChannel(256))
        results = mesh.session.declare_subscriber("vm/*/detections", zenoh.handlers.FifoChannel(256))
        camera = mesh.start(
            "cam0", "camera", "--source", "synthetic:64x48", "--fps", "10", *tls_flags(mesh.ca, mesh.camera_pair)
        )
        # A certified service that is not a camera: may publish detections, never frames.
        with mesh.open(mesh.leaf("detector")) as spoofer:
            fake = m.Frame(
                camera_id="fake", seq=0, stamp_ns=1, width=2, height=1, encoding="bgr8", data=memoryview(bytes(6))
            )
            seen: dict[str, int] = {}
            deadline, until = time.monotonic() + 30, None
            while time.monotonic() < min(deadline, until or deadline):
                spoofer.put("vm/fake/frame", m.encode(fake), encoding=zenoh.Encoding(m.Frame.wire_encoding()))
                spoofer.put("vm/fake/detections", b"not even a message")
                for sub in (frames, results):
                    while (sample := sub.try_recv()) is not None:
                        seen[str(sample.key_expr)] = seen.get(str(sample.key_expr), 0) + 1
                if until is None and seen.get("vm/cam0/frame"):
                    until = time.monotonic() + 3.0  # the camera is through: 3 s more of both
                time.sleep(0.05)
        print(f"ACL: messages seen by a 'monitor' certificate {seen}")
        assert seen.get("vm/cam0/frame", 0) >= 10, (seen, camera.log()[-2000:])
        assert seen.get("vm/fake/detections", 0) >= 10, seen  # the spoofer is connected...
        assert "vm/fake/frame" not in seen, seen  # ... but its frames are refused
        assert mesh.tokens("camera") == ["vm/svc/camera/cam0"]
    finally:
        mesh.close()
