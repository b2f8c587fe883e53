"""Scans from ROS bags: ROS 1 `.bag`, ROS 2 `.db3` and `.mcap` (or a ROS 2 bag folder),
one `sensor_msgs/PointCloud2` message read with `rosbags`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rebartie.shared.scan_io.common import FormatError
from rebartie.shared.scan_io.options import ScanOptions
from rebartie.shared.scan_io.pointcloud2 import read_pointcloud2

BAG_EXTENSIONS = (".bag", ".db3", ".mcap")
POINTCLOUD2 = ("sensor_msgs/msg/PointCloud2", "sensor_msgs/PointCloud2")
_EPOCH_S = 1e9  # a --time above this is epoch seconds, below it seconds from the bag's start


def _cloud_connections(reader: Any, topic: str | None) -> list:
    """The connections of the one PointCloud2 topic asked for (or the bag's only one)."""
    clouds = sorted({c.topic for c in reader.connections if c.msgtype in POINTCLOUD2})
    if topic is None:
        if not clouds:
            listed = ", ".join(sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections}))
            raise FormatError(
                f"bag holds no sensor_msgs/PointCloud2 topic (topics: {listed or 'none'})"
            )
        if len(clouds) > 1:
            raise FormatError(
                f"bag holds {len(clouds)} PointCloud2 topics ({', '.join(clouds)}): "
                "choose one with --topic or scan_options.topic"
            )
        topic = clouds[0]
    chosen = [c for c in reader.connections if c.topic == topic]
    if not chosen:
        raise FormatError(
            f"bag has no topic '{topic}' (PointCloud2 topics: {', '.join(clouds) or 'none'})"
        )
    if chosen[0].msgtype not in POINTCLOUD2:
        raise FormatError(
            f"topic '{topic}' holds {chosen[0].msgtype}, "
            "not a point cloud (sensor_msgs/PointCloud2)"
        )
    return chosen


def _pick(reader: Any, connections: list, options: ScanOptions) -> tuple[Any, bytes]:
    """The (connection, raw message) that `options` selects on the topic."""
    start_ns = None
    if options.time_s is not None:
        offset = 0 if options.time_s >= _EPOCH_S else reader.start_time
        start_ns = offset + round(options.time_s * 1e9)
    wanted = options.message or 0
    count = 0
    for connection, _timestamp, raw in reader.messages(connections=connections, start=start_ns):
        if start_ns is not None or count == wanted:
            return connection, raw
        count += 1
    topic = connections[0].topic
    if start_ns is not None:
        raise FormatError(f"topic '{topic}' has no message at or after time {options.time_s:g} s")
    raise FormatError(f"topic '{topic}' has {count} messages: there is no message {wanted}")


def read_bag(
    path: Path, options: ScanOptions, max_points: int
) -> tuple[np.ndarray, np.ndarray | None, str]:
    """Points, colours and `frame_id` of the PointCloud2 message `options` picks in a bag."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    try:
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            connections = _cloud_connections(reader, options.topic)
            connection, raw = _pick(reader, connections, options)
            message: Any = reader.deserialize(raw, connection.msgtype)
    except FormatError:
        raise
    except Exception as error:  # rosbags, sqlite and mcap each raise their own kinds
        raise FormatError(f"not a readable ROS bag ({type(error).__name__}: {error})") from None
    points, colors = read_pointcloud2(message, max_points)
    return points, colors, str(message.header.frame_id)
