"""A recording (MCAP) as tables: one numpy array per channel, its time as the first column, for analysis.

`read_tables("session.mcap")` gives, for each JSON channel, a `Table`: ``data`` an (n, k) float64 array
whose first column ``t`` is the log time (the recorder's receive time) in seconds from the recording's
first message, then every number of the messages flattened (``position.0``, ``direction.2``,
``rotation.1.0``; ``true``/``false`` as 1/0; a field a message lacks, or null, as NaN). Text fields
(``state``, ``fault``, ``message``) are kept beside it in ``text``, one entry per row; what is neither
(lists of tables, as a scene's entities; a field null in every message) is named in ``skipped``,
never dropped unsaid. No pandas needed;
``pandas.DataFrame(table.data, columns=table.columns).set_index("t")`` makes a DataFrame of one.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader

from wristctl.config import WristctlError


class TablesError(WristctlError):
    """A recording that cannot be read into tables; the message names the file and why."""


@dataclass
class Table:
    """One channel of a recording: ``data`` (n, k) float64 with ``columns`` naming its k columns, ``t`` first.

    Attributes
    ----------
    topic : str
        The channel's topic (``/wrist/measured_js``).
    schema : str
        Its schema's name (``wristctl.measured_js``).
    columns : tuple of str
        ``t`` (s from the recording's first message), then the flattened numeric fields, in the order first seen.
    data : ndarray, shape (n, k)
        One row per message, in log-time order; NaN where a message lacks a field or has null.
    text : dict of str to list
        Each text field: its value in each row (None where a message lacks it).
    skipped : dict of str to str
        Fields that are neither numbers nor text (lists of tables, ...), each with what they held.
    t0_ns : int
        The log time (ns since the epoch) that ``t`` counts from: the recording's first message.
    """

    topic: str
    schema: str
    columns: tuple[str, ...]
    data: np.ndarray
    text: dict[str, list[str | None]] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    t0_ns: int = 0

    def __len__(self) -> int:
        return int(self.data.shape[0])

    def __getitem__(self, column: str) -> np.ndarray:
        """The column named `column` (a view of ``data``); KeyError naming the columns there are."""
        try:
            return self.data[:, self.columns.index(column)]
        except ValueError:
            raise KeyError(f"{self.topic} has no column {column!r} (its columns: {', '.join(self.columns)})") from None


def _flatten(value: Any, name: str, numbers: dict[str, float], text: dict[str, str], skipped: dict[str, str]) -> None:
    if isinstance(value, bool):
        numbers[name] = 1.0 if value else 0.0
    elif isinstance(value, (int, float)):
        numbers[name] = float(value)
    elif value is None:  # a number or a text missing: the table has NaN or None there
        skipped.setdefault(name, "null in every message")
    elif isinstance(value, str):
        text[name] = value
    elif isinstance(value, dict):
        for k, v in value.items():
            _flatten(v, f"{name}.{k}" if name else str(k), numbers, text, skipped)
    elif isinstance(value, list) and all(isinstance(v, (int, float, bool, list)) or v is None for v in value):
        for i, v in enumerate(value):
            _flatten(v, f"{name}.{i}", numbers, text, skipped)
    else:
        skipped.setdefault(name, f"a {type(value).__name__} of {len(value)} tables or mixed values")


def read_tables(path: str | Path, topics: Iterable[str] | None = None) -> dict[str, Table]:
    """Every JSON channel of the recording at `path` (or those of `topics`) as a `Table`, by topic.

    The whole recording is read into memory (as a DataFrame would be). A channel whose messages are not
    JSON is left out and named in the TablesError raised if it was asked for in `topics`. A recording cut
    short (no summary) is read in the file's order as far as its chunks are whole.
    """
    want = set(topics) if topics is not None else None
    rows: dict[int, list[tuple[int, dict[str, float], dict[str, str]]]] = {}
    meta: dict[int, tuple[str, str]] = {}
    skipped: dict[int, dict[str, str]] = {}
    not_json: dict[str, str] = {}
    try:
        f = open(path, "rb")  # noqa: SIM115 (closed below)
    except OSError as e:
        raise TablesError(f"{path}: cannot be read: {e.strerror or e}") from None
    with f:
        try:
            for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
                if want is not None and channel.topic not in want:
                    continue
                if channel.message_encoding != "json":
                    not_json[channel.topic] = channel.message_encoding
                    continue
                numbers: dict[str, float] = {}
                text: dict[str, str] = {}
                sk = skipped.setdefault(channel.id, {})
                try:
                    _flatten(json.loads(message.data), "", numbers, text, sk)
                except ValueError as e:
                    raise TablesError(
                        f"{path}: a message of {channel.topic} at log time {message.log_time} ns is not JSON: {e}"
                    ) from None
                meta.setdefault(channel.id, (channel.topic, schema.name if schema is not None else ""))
                rows.setdefault(channel.id, []).append((message.log_time, numbers, text))
        except Exception as e:  # the mcap reader's own errors: a file that is not MCAP, or cut short
            if not rows:
                raise TablesError(f"{path}: not a readable MCAP file ({str(e) or type(e).__name__})") from None
    missing = sorted((want or set()) - {t for t, _ in meta.values()})
    if missing:
        why = [
            f"{t} ({'its messages are ' + not_json[t] + ', not JSON' if t in not_json else 'no messages'})"
            for t in missing
        ]
        raise TablesError(f"{path}: no table for {', '.join(why)}")
    t0 = min((r[0][0] for r in rows.values() if r), default=0)
    out: dict[str, Table] = {}
    for cid, rs in rows.items():
        rs.sort(key=lambda r: r[0])  # a file cut short is read in its own order
        names: dict[str, None] = {}
        texts: dict[str, None] = {}
        for _t, numbers, text in rs:
            names.update(dict.fromkeys(numbers))
            texts.update(dict.fromkeys(text))
        cols = ("t", *names)
        data = np.full((len(rs), len(cols)), math.nan)
        index = {c: i for i, c in enumerate(cols)}
        for i, (t, numbers, _text) in enumerate(rs):
            data[i, 0] = (t - t0) / 1e9
            for k, v in numbers.items():
                data[i, index[k]] = v
        sk = {k: v for k, v in skipped.get(cid, {}).items() if k not in names and k not in texts}
        topic, schema_name = meta[cid]
        out[topic] = Table(
            topic,
            schema_name,
            cols,
            data,
            {k: [text.get(k) for _t, _n, text in rs] for k in texts},
            sk,
            t0,
        )
    return dict(sorted(out.items()))
