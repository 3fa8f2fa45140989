"""``visionmesh track``: the pipeline's camera stamping, detector and tracker in one process, no
Zenoh, in the habits of ``yolo track`` (cli.py composes frames.py, detect.py, tracking.py and
outputs.py)."""
