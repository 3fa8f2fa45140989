"""How many frames a detector works on at once, and on how many threads each: the one rule.

The detector's own defaults (``--workers 0 --threads 0``) and ``visionmesh up``
(services/up/launcher.py) both take their layout from :func:`layout`, so a detector started by
hand and one started by ``up`` on the same cores run alike.
"""

from __future__ import annotations

from typing import Literal

MAX_WORKERS = 8
"""The most frames one detector runs at once by default (``--workers`` allows up to 64): more
cores than this go to each worker as threads."""


def layout(
    flow: Literal["live", "lossless"], replicas: int, cpus: int, *, workers: int = 0, beside_pipeline: bool = False
) -> tuple[int, int]:
    """(workers, threads) for each of ``replicas`` detectors sharing ``cpus`` cores.

    Measured in bench/detector.py (the service alone) and bench/pipeline.py (under ``up``):

    - **lossless**: one single-threaded frame per core of the detector's share, at most
      :data:`MAX_WORKERS` (further cores become threads of each worker). Independent frames
      need no barrier across cores after every layer, and a worker that loses its core to
      the camera holds no other up: on 2 cores this detects 1.3-1.4x the frames of one frame
      on both cores. It takes every core even beside the rest of the pipeline.
    - **live**: one frame at a time on all of the share (the freshest result). Beside the
      camera, tracker and monitor (``beside_pipeline``) it leaves them a core: onnxruntime
      busy-waits on every thread it has, which would starve them, and itself.

    Args:
        flow: the detector's ``--flow``.
        replicas: detectors sharing the cores (at least 1).
        cpus: the cores they may run on (shared.procs.usable_cpus()).
        workers: frames each detector runs at once when fixed (``--workers``); 0: the rule's.
        beside_pipeline: the other services run on the same cores (``visionmesh up``).

    Returns:
        ``(workers, threads)``: the share of cores split among the workers, at least one
        thread each; ``threads == 0`` (onnxruntime's own default, every core) for a lone live
        detector with one worker and all the cores to itself.
    """
    replicas, cpus = max(1, replicas), max(1, cpus)
    if flow == "lossless":
        share = max(1, cpus // replicas)
        workers = workers or min(share, MAX_WORKERS)
        return workers, max(1, share // workers)
    share = max(1, (cpus - 1 if beside_pipeline else cpus) // replicas)
    workers = workers or 1
    if workers == 1 and replicas == 1 and not beside_pipeline:
        return 1, 0
    return workers, max(1, share // workers)
