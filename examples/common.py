"""Zenoh config flags shared by the examples, as in zenoh-python's examples/common.py."""
import argparse
import json

import zenoh


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("-e", "--connect", action="append", default=[], help="endpoint to connect to")
    p.add_argument("-l", "--listen", action="append", default=[], help="endpoint to listen on")
    p.add_argument("-m", "--mode", choices=["peer", "client"], default="peer")
    p.add_argument("--no-multicast-scouting", action="store_true")
    p.add_argument("--prefix", default="vm", help="the deployment's key prefix")
    p.add_argument("--camera", default="*", help="camera id (default: all)")
    return p


def config(args) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(args.mode))
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    if args.listen:
        conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    if args.no_multicast_scouting:
        conf.insert_json5("scouting/multicast/enabled", "false")
    return conf
