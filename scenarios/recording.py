"""Recordings of sessions as MCAP files that Foxglove opens: typed JSON channels, metadata, attachments.

Every channel carries JSON messages (message encoding ``json``) and a real JSON Schema (schema
encoding ``jsonschema``) from `scenarios.schemas`: ``/{prefix}/{key}`` for each wire key
(``wristctl.<key>``) and for the channels derived for Foxglove (``/{prefix}/scene`` as
foxglove.SceneUpdate, ``tf``, ``log``, ``joint_limits``, ``rejected``). A message's log time is
when the recorder received it; its publish time is the sender's ``stamp`` (the log time when the
message has none). Files carry metadata records (configuration, versions, scenario) and
attachments (the configuration's TOML files) as their writer gives them.

`RecordingWriter` writes as it goes: messages collect in a chunk of `chunk_size` bytes that is
written out when full, so a long session never sits in memory. Compressed with zstd when the
`zstandard` package is importable, else uncompressed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from wristctl.scenarios import schemas

try:  # optional: the mcap writer compresses only with it
    import zstandard  # noqa: F401

    _COMPRESSION = CompressionType.ZSTD
except ImportError:
    _COMPRESSION = CompressionType.NONE

#: Written out (to the file) whenever this many bytes of messages have collected.
CHUNK_BYTES = 256 * 1024


def topic(prefix: str, name: str) -> str:
    """The recording's topic of key or derived channel `name`: ``/wrist/measured_js``."""
    return f"/{prefix}/{name}"


def schema_title(name: str) -> str:
    """The schema title of a wire key or derived channel (``measured_js`` -> ``wristctl.measured_js``)."""
    if name in schemas.WIRE:
        title: str = schemas.WIRE[name]["title"]
        return title
    if name in schemas.DERIVED:
        return schemas.DERIVED[name]
    raise KeyError(
        f"no schema for channel {name!r}: not a wire key ({', '.join(schemas.WIRE)}) "
        f"nor a derived channel ({', '.join(schemas.DERIVED)})"
    )


def stamp_ns(msg: dict[str, Any], default: int) -> int:
    """The sender's stamp of a message in ns, or `default` when it has none (or no usable one)."""
    s = msg.get("stamp")
    if isinstance(s, (int, float)) and not isinstance(s, bool) and math.isfinite(s) and 0 <= s < 1e11:
        return int(round(s * 1e9))
    return default


class RecordingWriter:
    """An MCAP file being written (see the module docstring). Use as a context manager or call `close`."""

    def __init__(self, path: Path | str, *, library: str = "wristctl", chunk_size: int = CHUNK_BYTES) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 (closed by close(), after the writer's footer)
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=_COMPRESSION)
        self._writer.start(profile="", library=library)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._closed = False

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _channel(self, topic_: str, title: str) -> int:
        cid = self._channels.get(topic_)
        if cid is None:
            sid = self._schemas.get(title)
            if sid is None:
                data = json.dumps(schemas.by_title(title), separators=(",", ":")).encode()
                sid = self._schemas[title] = self._writer.register_schema(name=title, encoding="jsonschema", data=data)
            cid = self._channels[topic_] = self._writer.register_channel(
                topic=topic_, message_encoding="json", schema_id=sid
            )
            self.counts[topic_] = 0
        return cid

    def write(
        self,
        topic_: str,
        title: str,
        message: dict[str, Any],
        log_time_ns: int,
        publish_time_ns: int | None = None,
        data: bytes | None = None,
    ) -> None:
        """One message on `topic_` (schema `title`); publish time defaults to the message's stamp.

        `data`: the message's JSON bytes when the caller has them already (a payload as it arrived).
        """
        cid = self._channel(topic_, title)
        if data is None:
            data = json.dumps(message, allow_nan=False, separators=(",", ":")).encode()
        pub = stamp_ns(message, log_time_ns) if publish_time_ns is None else publish_time_ns
        n = self.counts[topic_] = self.counts[topic_] + 1
        self._writer.add_message(channel_id=cid, log_time=log_time_ns, data=data, publish_time=pub, sequence=n)

    def metadata(self, name: str, values: dict[str, Any]) -> None:
        """A metadata record: `values` as strings (anything not a string as JSON)."""
        self._writer.add_metadata(
            name, {str(k): v if isinstance(v, str) else json.dumps(v, default=str) for k, v in values.items()}
        )

    def attach(self, name: str, data: bytes, media_type: str, log_time_ns: int, create_time_ns: int = 0) -> None:
        """An attachment (e.g. a TOML file in force)."""
        self._writer.add_attachment(
            create_time=create_time_ns, log_time=log_time_ns, name=name, media_type=media_type, data=data
        )

    def close(self) -> None:
        """Finish the file (summary, indexes, footer); idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]  # mcap leaves Writer.finish unannotated
        finally:
            self._file.close()


def write_mcap(path: Path | str, messages: list[tuple[float, str, dict[str, Any]]]) -> Path:
    """Write (receive time s, topic, message) triples, topics like ``/wrist/measured_js``, in time order.

    The schema of each topic follows its last part (a wire key or a derived channel).
    """
    with RecordingWriter(path) as w:
        for t, topic_, msg in sorted(messages, key=lambda m: m[0]):
            w.write(topic_, schema_title(topic_.rsplit("/", 1)[-1]), msg, int(round(t * 1e9)))
    return Path(path)


def read_mcap(path: Path | str) -> Iterator[tuple[float, str, dict[str, Any]]]:
    """(log time s, topic, message) of every JSON message in a recording, in log-time order."""
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.message_encoding == "json":
                yield message.log_time / 1e9, channel.topic, json.loads(message.data)
