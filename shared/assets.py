"""Model and demo-video assets: fetched once from their public addresses, pinned by sha256.

``--assets DIR`` (or ``$VISIONMESH_ASSETS``) names a folder laid out like ``models/``,
``videos/``; its files are used as given, without a checksum (it may hold another export of
the same weights). Otherwise files live in a cache folder and are downloaded on first use.
"""

from __future__ import annotations

import hashlib
import os
import sys
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from shared.settings import UsageError


@dataclass(frozen=True)
class Asset:
    relpath: str
    url: str
    sha256: str
    size: int | None = None
    licence: str = ""


ASSETS = {
    "yolox_nano": Asset(
        "models/yolox_nano.onnx",
        "https://github.com/Megvii-BaseDetection/YOLOX/releases/download/0.1.1rc0/yolox_nano.onnx",
        "c789161ed43c8269fcd4e67c67eeeb4e80c622da2eb296a20bc6007bd18a0b7d",
        3_659_407,
        "Apache-2.0, Megvii Inc. (YOLOX)",
    ),
    "demo_video": Asset(
        "videos/one-by-one-person-detection.mp4",
        "https://github.com/intel-iot-devkit/sample-videos/raw/master/one-by-one-person-detection.mp4",
        "a5964aa259099a482a8b360ffc2c57b5a30f84d5919236a4dad01f8e929ac07c",
        licence="CC BY 4.0, Intel Corporation (Intel IoT DevKit sample videos)",
    ),
}


def cache_dir() -> Path:
    base = os.environ.get("VISIONMESH_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "visionmesh"
    )
    return Path(base)


CHECKOUT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
"""Where the tests and benchmarks find their material without ``$VISIONMESH_ASSETS``: the
``shared/data`` folder beside this checkout."""


def override_dir(assets: str | None = None, beside_checkout: bool = False) -> Path | None:
    """The assets folder to use instead of the cache, as an absolute path: ``assets`` (``--assets
    DIR``), else ``$VISIONMESH_ASSETS``, else with ``beside_checkout`` (the tests, the benchmarks)
    ``CHECKOUT_DATA``; None where there is none (the services then use the cache)."""
    value = assets or os.environ.get("VISIONMESH_ASSETS")
    if value:
        return Path(value).expanduser().resolve()
    return CHECKOUT_DATA if beside_checkout else None


def resolve(name: str, assets: str | None = None, download: bool = True) -> Path:
    """The local path of asset ``name``, downloading it into the cache if needed."""
    asset = ASSETS[name]
    folder = override_dir(assets)
    if folder is not None:
        path = folder / asset.relpath
        if not path.is_file():
            raise UsageError(f"asset {asset.relpath} not found in the assets folder {folder}")
        return path
    path = cache_dir() / asset.relpath
    mismatch = ""
    if path.is_file():
        actual = sha256_of(path)
        if actual == asset.sha256:
            return path
        mismatch = (
            f"{path} has sha256 {actual}, expected {asset.sha256} (another file or export:"
            f" delete it to fetch the pinned one, or pass --assets DIR to use your own as it is)"
        )
    if not download:
        raise UsageError(mismatch or f"asset {asset.relpath} is not in the cache {cache_dir()}")
    try:
        fetch(asset, path)
    except UsageError as exc:
        raise UsageError(f"{mismatch}; {exc}" if mismatch else str(exc)) from None
    return path


def resolve_source(source: str, assets: str | None = None) -> str:
    """A camera source as given, except ``demo``: the demo video's local path (fetched if needed)."""
    return str(resolve("demo_video", assets or None)) if source == "demo" else source


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def fetch(asset: Asset, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(path.suffix + ".part")
    digest = hashlib.sha256()
    try:
        with urllib.request.urlopen(asset.url, timeout=30) as response, open(partial, "wb") as out:
            total = int(response.headers.get("Content-Length") or asset.size or 0)
            with _progress(total, path.name) as bar:
                for chunk in iter(lambda: response.read(1 << 16), b""):
                    out.write(chunk)
                    digest.update(chunk)
                    bar.update(len(chunk))
    except (urllib.error.URLError, OSError, TimeoutError) as exc:
        partial.unlink(missing_ok=True)
        raise UsageError(
            f"cannot download {asset.relpath} from {asset.url} ({getattr(exc, 'reason', exc)});"
            f" put the file at {path} or pass --assets DIR"
        ) from None
    if digest.hexdigest() != asset.sha256:
        partial.unlink(missing_ok=True)
        raise UsageError(f"{asset.url} has sha256 {digest.hexdigest()}, expected {asset.sha256}")
    partial.replace(path)


def _progress(total: int, name: str):
    from tqdm import tqdm

    return tqdm(total=total or None, unit="B", unit_scale=True, desc=f"fetching {name}", file=sys.stderr, disable=None)
