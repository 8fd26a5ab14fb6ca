"""Recordings of runs as MCAP files (JSON messages, one channel per key) that Foxglove opens."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterator

from mcap.reader import make_reader
from mcap.writer import Writer

_SCHEMA = json.dumps({"type": "object", "additionalProperties": True}).encode()


def write_mcap(path: Path | str, messages: list[tuple[float, str, dict[str, Any]]]) -> Path:
    """Write (wall-clock time s, topic, message) triples; topics like ``/wrist/measured_js``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="wristctl")
        schema = w.register_schema(name="wristctl.json", encoding="jsonschema", data=_SCHEMA)
        channels: dict[str, int] = {}
        for t, topic, msg in sorted(messages, key=lambda m: m[0]):
            if topic not in channels:
                channels[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=schema)
            ns = int(t * 1e9)
            w.add_message(channel_id=channels[topic], log_time=ns, publish_time=ns,
                          data=json.dumps(msg, allow_nan=False).encode())
        w.finish()
    return path


def read_mcap(path: Path | str) -> Iterator[tuple[float, str, dict[str, Any]]]:
    """(time s, topic, message) of every message in a recording, in log-time order."""
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            yield message.log_time / 1e9, channel.topic, json.loads(message.data)
