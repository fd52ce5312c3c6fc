"""Reading bags with `rosbags` (its own MCAP reader and CDR codec, none of this project's code),
for tests that check what the project wrote."""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path


def read_rosbags(path: Path):
    """({topic: [(log_time, decoded, raw bytes)]}, {topic: msgtype}, rosbags' typestore)."""
    from rosbags.highlevel import AnyReader

    messages, types = defaultdict(list), {}
    with AnyReader([Path(path)]) as reader:
        for connection in reader.connections:
            types[connection.topic] = connection.msgtype
        for connection, timestamp, raw in reader.messages():
            messages[connection.topic].append(
                (timestamp, reader.deserialize(raw, connection.msgtype), bytes(raw)))
        store = reader.typestore
    return messages, types, store
