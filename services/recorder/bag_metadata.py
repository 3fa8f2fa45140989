"""``metadata.yaml`` for a folder of recorded MCAP files, so that ``ros2 bag info/play FOLDER``
open it as one bag.

The fields are the ones rosbag2 reads for a bag of version 8 (``rosbag2_storage/yaml.hpp``,
``convert<BagMetadata>::decode``, under the top-level ``rosbag2_bagfile_information`` key of
``metadata_io.cpp``); the counts and times come from each file's own MCAP summary.
"""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader
from ruamel.yaml import YAML  # rosbags' own YAML library: no extra dependency

VERSION = 8
"""Bag metadata version: the QoS profiles are the v8 strings our channels carry."""


def _file_summary(path: Path) -> tuple[dict, dict[str, dict], int, int]:
    """(file entry, {topic: topic entry}, first log time, last log time) of one finished file."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None or summary.statistics is None:
        raise ValueError(f"{path} has no summary")
    stats = summary.statistics
    topics: dict[str, dict] = {}
    for cid, channel in summary.channels.items():
        schema = summary.schemas.get(channel.schema_id)
        entry = topics.setdefault(
            channel.topic,
            {
                "topic_metadata": {
                    "name": channel.topic,
                    "type": schema.name if schema else "",
                    "serialization_format": channel.message_encoding,
                    "offered_qos_profiles": channel.metadata.get("offered_qos_profiles", ""),
                    "type_description_hash": channel.metadata.get("topic_type_hash", ""),
                },
                "message_count": 0,
            },
        )
        entry["message_count"] += stats.channel_message_counts.get(cid, 0)
    first, last = (stats.message_start_time, stats.message_end_time) if stats.message_count else (0, 0)
    file_entry = {
        "path": path.name,
        "starting_time": {"nanoseconds_since_epoch": first},
        "duration": {"nanoseconds": last - first},
        "message_count": stats.message_count,
    }
    return file_entry, topics, first, last


def bag_metadata(files: list[Path], ros_distro: str) -> dict:
    """The ``metadata.yaml`` document of ``files`` (finished MCAP files of one folder, in order)."""
    entries: list[dict] = []
    topics: dict[str, dict] = {}
    first: int | None = None
    last = 0
    for path in files:
        entry, file_topics, start, end = _file_summary(path)
        entries.append(entry)
        for name, topic in file_topics.items():
            have = topics.setdefault(name, topic)
            if have is not topic:
                have["message_count"] += topic["message_count"]
        if entry["message_count"]:
            first = start if first is None else min(first, start)
            last = max(last, end)
    first = first or 0
    return {
        "rosbag2_bagfile_information": {
            "version": VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": max(0, last - first)},
            "starting_time": {"nanoseconds_since_epoch": first},
            "message_count": sum(e["message_count"] for e in entries),
            "topics_with_message_count": list(topics.values()),
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [e["path"] for e in entries],
            "files": entries,
            "custom_data": {},
            "ros_distro": ros_distro,
        }
    }


def write_bag_metadata(folder: Path, files: list[Path], ros_distro: str) -> Path:
    out = folder / "metadata.yaml"
    tmp = out.with_suffix(".yaml.tmp")
    writer = YAML(typ="safe", pure=True)
    writer.default_flow_style = False
    with open(tmp, "w") as f:
        writer.dump(bag_metadata(files, ros_distro), f)
    tmp.replace(out)
    return out
