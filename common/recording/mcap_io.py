"""MCAP writing and reading for the run's recordings (contract: docs/contract.md).

Layout of a recording:

- one JSON Schema per message type, schema encoding ``jsonschema``: ``dmpc.<type>`` (from
  ``common.bus.messages``) and the Foxglove ``foxglove.*`` schemas (``common.recording.foxglove``);
- one channel per topic, message encoding ``json``; topics are the run's key expressions;
- ``log_time`` is the run's simulated time when the message came (ns from the run's
  first step: Foxglove's timeline is the run's own) and ``publish_time`` the recorder's
  receive time (ns since the Unix epoch); the sender's stamp is the message's ``stamp_ns``
  (recordings made before this layout have the receive time as ``log_time`` and the
  sender's stamp as ``publish_time``: the analysis reads only the messages' own stamps);
- chunks compressed with zstd, flushed by the recorder at least every
  ``recorder.core.FLUSH_INTERVAL_S`` (0.5 s) and after each of the plant's events, so a
  file whose writer died before ``finish()`` still gives back every flushed chunk
  (``read_recording`` falls back to a stream reader for such files);
- a run's recording is one or more segments in its run directory: ``run.mcap``, then
  ``run-2.mcap``, ``run-3.mcap``, ... when the recorder was restarted; all but the last
  may be unfinished. ``run_segments`` lists them, ``read_run`` reads them all.

Every message of a run is kept: a payload that is not valid for its type is written as it
came, on its topic's channel (schema id 0 when the topic has no known type).
"""

from __future__ import annotations

import re
import struct
import threading
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from common.bus import codec
from common.bus.messages import TYPES, MessageError
from common.recording import foxglove

SCHEMA_ENCODING = codec.SCHEMA_ENCODING
MESSAGE_ENCODING = codec.MESSAGE_ENCODING
LIBRARY = "transformer-dmpc recorder (mcap-python)"


def dmpc_schema_name(type_name: str) -> str:
    """Schema name of a message type in the MCAP, e.g. ``state`` -> ``dmpc.state``."""
    return f"dmpc.{type_name}"


def schema_data(schema_name: str) -> bytes:
    """The JSON Schema bytes registered for ``schema_name`` (``dmpc.*`` or ``foxglove.*``).

    Raises ``KeyError`` for a name that is neither a message type nor a vendored Foxglove
    schema.
    """
    if schema_name == foxglove.METRICS:
        return codec.encode(foxglove.metrics_schema())
    if schema_name.startswith("dmpc."):
        mtype = TYPES[schema_name[len("dmpc.") :]]
        return codec.encode(mtype.schema())
    if schema_name.startswith("foxglove."):
        return codec.encode(foxglove.load_schema(schema_name))
    raise KeyError(schema_name)


class McapRecorderWriter:
    """An MCAP file being recorded: schemas and channels registered on first use.

    Thread-safe (one lock around the ``mcap`` writer); ``finish()`` may be called more
    than once, and ``write``/``flush`` after it raise ``ValueError``.
    """

    def __init__(self, path: str, chunk_size: int = 1 << 20, metadata: dict | None = None):
        """Create (truncate) ``path`` and write the MCAP header.

        ``chunk_size`` is the uncompressed size (bytes) past which a chunk is written out
        even without ``flush()``. ``metadata`` (str -> str) goes in a ``dmpc.run`` metadata
        record. Raises ``OSError`` if the file cannot be created.
        """
        self.path = str(path)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=LIBRARY)
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str | None], int] = {}
        self._finished = False
        self.message_count = 0
        self.counts: dict[str, int] = defaultdict(int)  #: messages written per topic
        if metadata:
            self._writer.add_metadata("dmpc.run", {str(k): str(v) for k, v in metadata.items()})

    @property
    def finished(self) -> bool:
        return self._finished

    def _schema_id(self, schema_name: str | None) -> int:
        if schema_name is None:
            return 0
        sid = self._schemas.get(schema_name)
        if sid is None:
            sid = self._writer.register_schema(
                schema_name, SCHEMA_ENCODING, schema_data(schema_name)
            )
            self._schemas[schema_name] = sid
        return sid

    def _channel_id(self, topic: str, schema_name: str | None) -> int:
        cid = self._channels.get((topic, schema_name))
        if cid is None:
            cid = self._writer.register_channel(
                topic, MESSAGE_ENCODING, self._schema_id(schema_name)
            )
            self._channels[(topic, schema_name)] = cid
        return cid

    def write(
        self,
        topic: str,
        payload: bytes,
        log_time_ns: int,
        publish_time_ns: int,
        schema_name: str | None,
    ) -> None:
        """Append one message to the current chunk.

        ``log_time_ns`` (simulated time) and ``publish_time_ns`` (receive time) are ns; a
        value outside [0, 2**64) is replaced by the other one (or 0).
        ``schema_name`` None means the topic has no known type (schema id 0).
        """
        log_time_ns = _u64(log_time_ns, 0)
        publish_time_ns = _u64(publish_time_ns, log_time_ns)
        with self._lock:
            if self._finished:
                raise ValueError(f"{self.path}: recording already finished")
            cid = self._channel_id(topic, schema_name)
            self._writer.add_message(
                cid,
                log_time=log_time_ns,
                data=bytes(payload),
                publish_time=publish_time_ns,
                sequence=self.message_count & 0xFFFFFFFF,
            )
            self.message_count += 1
            self.counts[topic] += 1

    def write_json(
        self, topic: str, msg: dict, log_time_ns: int, publish_time_ns: int, schema_name: str
    ) -> None:
        """``write`` of a dict as compact JSON (no NaN or infinity)."""
        payload = codec.encode_finite(msg)
        self.write(topic, payload, log_time_ns, publish_time_ns, schema_name)

    def flush(self) -> None:
        """Write out the chunk in progress (if it holds messages) and flush the file, so a
        reader of an unfinished file (writer killed) recovers everything written so far."""
        with self._lock:
            if self._finished:
                raise ValueError(f"{self.path}: recording already finished")
            self._writer.flush()

    def finish(self) -> None:
        """Write the last chunk, the indexes and the summary, and close the file (idempotent)."""
        with self._lock:
            if self._finished:
                return
            self._finished = True
            try:
                self._writer.finish()
            finally:
                self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.finish()


def _u64(value, fallback: int) -> int:
    if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 2**64:
        return value
    return fallback


# -- reading ------------------------------------------------------------------------------
class RecordedMessage(NamedTuple):
    """One message as ``read_messages`` gives it: (topic, log_time, publish_time, data),
    times in ns since the Unix epoch, ``data`` the decoded JSON (None if not JSON)."""

    topic: str
    log_time: int
    publish_time: int
    data: object


class RecordEntry(NamedTuple):
    """One message with everything the file says about it: ``raw`` the payload bytes as
    recorded, ``schema_name`` its channel's schema (None: schema id 0), ``sequence`` the
    writer's running count."""

    topic: str
    log_time: int
    publish_time: int
    data: object
    raw: bytes
    schema_name: str | None
    sequence: int

    def message(self) -> RecordedMessage:
        return RecordedMessage(self.topic, self.log_time, self.publish_time, self.data)


class Recording(NamedTuple):
    """Everything ``read_recording`` found: ``entries`` in file order, ``schemas`` by id
    (name, encoding, data bytes), ``channels`` by id (topic, message encoding, schema id),
    ``finished`` False when the file had no valid summary and was read by the stream
    fallback, ``metadata`` by record name."""

    entries: list
    schemas: dict
    channels: dict
    finished: bool
    metadata: dict

    def messages(self) -> list:
        """The entries as ``RecordedMessage`` (topic, log_time, publish_time, data)."""
        return [e.message() for e in self.entries]

    def by_topic(self) -> dict:
        """Topic -> entries on it, in file order."""
        return group_by_topic(self.entries)

    def schema_of_topic(self) -> dict:
        """Topic -> schema name (None for schema id 0)."""
        out = {}
        for topic, _, schema_id in self.channels.values():
            sch = self.schemas.get(schema_id)
            out[topic] = sch[0] if sch else None
        return out


#: What a truncated file can raise while it is read (record cut short, chunk cut short or
#: corrupt, bad CRC).
_TRUNCATION_ERRORS = (
    McapError,
    struct.error,
    EOFError,
    ValueError,
    OSError,
    KeyError,
    zstandard.ZstdError,
)


def read_recording(path: str) -> Recording:
    """Read every message of an MCAP file.

    A finished file is read with the indexed reader (``SeekingReader``); a file without a
    valid summary (writer killed, file cut short) is read from the start with a
    ``StreamReader`` up to the first incomplete record, which recovers every chunk that was
    flushed before the writer died.
    """
    try:
        return _read_indexed(path)
    except _TRUNCATION_ERRORS:
        return _read_stream(path)


def read_messages(path: str, valid_only: bool = False) -> list:
    """Every message of the file as ``RecordedMessage`` (topic, log_time, publish_time,
    decoded dict), in file order. ``valid_only`` drops the payloads that are not valid for
    their ``dmpc.*`` type (the recorder keeps them; a consumer that indexes fields may not
    want them)."""
    entries = read_recording(path).entries
    if valid_only:
        entries = [e for e in entries if is_valid(e)]
    return [e.message() for e in entries]


def is_valid(entry: RecordEntry) -> bool:
    """False for an entry on a ``dmpc.*`` channel whose payload is not a valid message of
    that type; True otherwise (Foxglove and untyped channels are not checked here)."""
    if not entry.schema_name or not entry.schema_name.startswith("dmpc."):
        return True
    try:
        TYPES[entry.schema_name[len("dmpc.") :]].decode(entry.raw)
    except (MessageError, KeyError):
        return False
    return True


def group_by_topic(messages) -> dict:
    """Topic -> list of the messages (or entries) on it, each list in the given order."""
    out: dict[str, list] = defaultdict(list)
    for m in messages:
        out[m.topic].append(m)
    return dict(out)


def _decode(raw: bytes):
    """The JSON of a recorded payload, or None (not JSON: the recorder keeps what came,
    garbage included; RecursionError: nested deeper than the parser goes)."""
    return codec.decode_or_none(raw)


def _make_entry(msg: Message, channels: dict, schemas: dict) -> RecordEntry:
    topic, _, schema_id = channels[msg.channel_id]
    schema = schemas.get(schema_id)
    raw = bytes(msg.data)
    return RecordEntry(
        topic,
        msg.log_time,
        msg.publish_time,
        _decode(raw),
        raw,
        schema[0] if schema else None,
        msg.sequence,
    )


def _read_indexed(path: str) -> Recording:
    with open(path, "rb") as f:
        reader = SeekingReader(f)
        summary = reader.get_summary()
        if summary is None:
            raise McapError("no summary")
        schemas = {i: (s.name, s.encoding, bytes(s.data)) for i, s in summary.schemas.items()}
        channels = {
            i: (c.topic, c.message_encoding, c.schema_id) for i, c in summary.channels.items()
        }
        messages = [
            _make_entry(m, channels, schemas)
            for _, _, m in reader.iter_messages(log_time_order=False)
        ]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return Recording(messages, schemas, channels, True, metadata)


def _read_stream(path: str) -> Recording:
    schemas, channels, messages, metadata = {}, {}, [], {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = (record.name, record.encoding, bytes(record.data))
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, record.message_encoding, record.schema_id)
                elif isinstance(record, Message):
                    messages.append(_make_entry(record, channels, schemas))
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
        except _TRUNCATION_ERRORS:
            pass  # the first incomplete record: everything before it is kept
    return Recording(messages, schemas, channels, False, metadata)


# -- a run's segments -----------------------------------------------------------------------
#: The first segment of a run's recording, in its run directory.
RUN_MCAP = "run.mcap"


def segment_path(first, n: int) -> Path:
    """The n-th segment (from 1) of the recording whose first segment is ``first``:
    ``run.mcap``, then ``run-2.mcap``, ``run-3.mcap``, ... beside it."""
    first = Path(first)
    return first if n == 1 else first.with_name(f"{first.stem}-{n}{first.suffix}")


def run_segments(run_dir_or_mcap) -> list[Path]:
    """The segments of one run's recording that exist, in order.

    A directory means its ``run.mcap`` and ``run-<n>.mcap`` (n >= 2); a file ``X.mcap``
    means itself and the ``X-<n>.mcap`` beside it (so ``run.mcap`` gives the whole run, and
    ``run-2.mcap``, which has no ``run-2-<n>.mcap``, gives itself). Segments come in the
    order of n; a missing number is skipped. Empty if there is no such file."""
    p = Path(run_dir_or_mcap)
    first = p / RUN_MCAP if p.is_dir() else p
    later = re.compile(re.escape(first.stem) + r"-([1-9][0-9]*)" + re.escape(first.suffix))
    numbered = []
    if first.parent.is_dir():
        for q in first.parent.iterdir():
            m = later.fullmatch(q.name)
            if m and int(m.group(1)) >= 2 and q.is_file():
                numbered.append((int(m.group(1)), q))
    return ([first] if first.is_file() else []) + [q for _, q in sorted(numbered)]


class SegmentInfo(NamedTuple):
    """What was read of one segment: ``finished`` True when its writer finished it (read by
    the indexed reader), False when it was recovered by the stream reader (writer killed);
    ``messages`` the number of messages read (recovered) from it."""

    path: str
    finished: bool
    messages: int

    def as_dict(self) -> dict:
        return self._asdict()


@dataclass(frozen=True)
class RunRecording:
    """A whole run's recording: every segment read, in segment order (``read_run``)."""

    segments: list  #: SegmentInfo of each segment, in order
    recordings: list  #: the Recording of each segment, in the same order

    @property
    def entries(self) -> list:
        """Every entry of every segment: segment after segment, each in file order."""
        return [e for rec in self.recordings for e in rec.entries]

    @property
    def finished(self) -> bool:
        """True when every segment was finished by its writer."""
        return all(s.finished for s in self.segments)

    @property
    def metadata(self) -> dict:
        """Metadata records by name; the first segment's record wins over later ones."""
        out: dict = {}
        for rec in reversed(self.recordings):
            out.update(rec.metadata)
        return out

    def messages(self, valid_only: bool = False) -> list:
        """Every message as ``RecordedMessage``, in order (``valid_only``: as in
        ``read_messages``)."""
        return [e.message() for e in self.entries if not valid_only or is_valid(e)]

    def by_topic(self) -> dict:
        """Topic -> entries on it, in order."""
        return group_by_topic(self.entries)


def read_run(run_dir_or_mcap) -> RunRecording:
    """Read every segment of a run (``run_segments``), each finished or not: a finished
    segment with the indexed reader, a killed one up to its last flushed chunk.

    Raises ``FileNotFoundError`` if the run has no segment."""
    paths = run_segments(run_dir_or_mcap)
    if not paths:
        raise FileNotFoundError(f"no recording at {run_dir_or_mcap}")
    recordings = [read_recording(str(p)) for p in paths]
    segments = [
        SegmentInfo(str(p), r.finished, len(r.entries))
        for p, r in zip(paths, recordings, strict=True)
    ]
    return RunRecording(segments, recordings)
