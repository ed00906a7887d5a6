"""Session recordings as MCAP files: the stack's messages, one channel per zenoh key. Pure file I/O (no zenoh).

Layout of a recording (https://mcap.dev/spec):

* profile ``uarr``; one **channel per key**, its topic the full key expression (``uarr/roller1/sensors/imu``);
* message encoding ``msgpack``: the payload is the wire bytes exactly as on zenoh (:func:`uarr.shared.codec.encode`),
  so a recorded payload can be republished unchanged and any msgpack client can read it;
* one **schema per message type**: name = the message tag (``Imu/1``), encoding ``jsonschema``, data =
  ``msgspec.json.schema(type)``. A channel keeps one schema: a key that changes type is an error;
* ``log_time`` = the receive stamp [ns] (when the message reached the recorder; on the simulator, sample time +
  latency), ``publish_time`` = the message's source stamp ``stamp_ns``, ``sequence`` = its ``seq``;
* chunked and compressed (zstd, else lz4, else none: whatever the installed ``mcap`` can write); indexed by
  chunk (time ranges, for seeking), without per-channel message indexes. The writer keeps every index in
  memory until it writes the summary; a message index adds one entry per channel to every chunk, and the
  recorder ends a chunk at every flush (once a second), so on a long session they grew its memory by the
  hour (issue 16's soak). Readers do not need them: a topic filter scans the chunks of the time range;
* metadata records (``name -> {str: str}``) for the session: scenario, programme, parameter file, versions.

Reading decodes through mcap's decoder-factory hook with :func:`uarr.shared.codec.decode_any`, so every message
comes back typed and validated; a payload that does not decode, or whose tag is not its channel's schema, is
returned as an :class:`Undecodable` entry (failures as data) unless ``strict``.
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from types import TracebackType
from typing import IO, Any, Literal

import msgspec
from mcap import writer as mcap_writer
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Schema
from mcap.well_known import MessageEncoding, SchemaEncoding

from uarr.shared.codec import DecodeError, decode_any, encode
from uarr.shared.messages import ALL_TYPES, AnyMessage, Message, tag_of

PROFILE = "uarr"
MAGIC = b"\x89MCAP0\r\n"
LIBRARY = "uarr-mcapio/1"
MESSAGE_ENCODING = MessageEncoding.MessagePack  # "msgpack"
SCHEMA_ENCODING = SchemaEncoding.JSONSchema  # "jsonschema"

Compression = Literal["zstd", "lz4", "none"]
_COMPRESSION = {
    "zstd": mcap_writer.CompressionType.ZSTD,
    "lz4": mcap_writer.CompressionType.LZ4,
    "none": mcap_writer.CompressionType.NONE,
}
_TYPES_BY_TAG: dict[str, type[Message]] = {tag_of(t): t for t in ALL_TYPES}
# chunk, attachment and metadata indexes; no message indexes (the module's docstring says why)
INDEXES = mcap_writer.IndexType.CHUNK | mcap_writer.IndexType.ATTACHMENT | mcap_writer.IndexType.METADATA


def supported_compression() -> tuple[Compression, ...]:
    """The compressions the installed mcap writer can write (its codecs are optional imports)."""
    out: list[Compression] = []
    if getattr(mcap_writer, "zstandard", None) is not None:
        out.append("zstd")
    if getattr(mcap_writer, "lz4", None) is not None:
        out.append("lz4")
    out.append("none")
    return tuple(out)


def available_compression() -> Compression:
    """The best compression the installed mcap writer supports: zstd, then lz4, then none."""
    return supported_compression()[0]


def schema_data(type_: type[Message]) -> bytes:
    """The JSON schema of a message type, as stored in the recording's schema record."""
    return json.dumps(msgspec.json.schema(type_), sort_keys=True).encode()


class RecordingError(ValueError):
    """A recording cannot be written or read as asked (the message names the file, key or record)."""


class RecordingWriter:
    """Write messages to an MCAP recording. Use as a context manager; ``close`` writes the summary.

    >>> with RecordingWriter("session.mcap") as rec:                                  # doctest: +SKIP
    ...     rec.write("uarr/roller1/sensors/imu", imu_msg, log_time_ns=t_rx_ns)
    """

    def __init__(
        self,
        output: str | os.PathLike[str] | IO[bytes],
        *,
        compression: Compression | None = None,
        chunk_size_bytes: int = 1 << 20,
        own_stream: bool = False,
    ) -> None:
        comp = available_compression() if compression is None else compression
        if comp not in supported_compression():
            raise RecordingError(f"compression {comp!r} is not available here; supported: {supported_compression()}")
        self.compression: Compression = comp
        self._own = own_stream or isinstance(output, str | os.PathLike)
        if isinstance(output, str | os.PathLike):
            try:
                self._stream: IO[bytes] = open(output, "wb")  # noqa: SIM115 - closed in close()
            except OSError as exc:
                raise RecordingError(f"{output}: cannot write: {exc.strerror or exc}") from exc
        else:
            self._stream = output
        self._writer = mcap_writer.Writer(
            self._stream,
            chunk_size=chunk_size_bytes,
            compression=_COMPRESSION[comp],
            use_chunking=True,
            index_types=INDEXES,
        )
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}  # key -> (channel id, tag)
        self.count = 0
        self._closed = False

    def _schema_id(self, type_: type[Message]) -> int:
        tag = tag_of(type_)
        sid = self._schemas.get(tag)
        if sid is None:
            sid = self._writer.register_schema(name=tag, encoding=SCHEMA_ENCODING, data=schema_data(type_))
            self._schemas[tag] = sid
        return sid

    def _channel_id(self, key: str, type_: type[Message]) -> int:
        tag = tag_of(type_)
        known = self._channels.get(key)
        if known is not None:
            if known[1] != tag:
                raise RecordingError(f"key {key!r} carries {known[1]}; got a {tag} message")
            return known[0]
        if not key or key.startswith("/") or "*" in key:
            raise RecordingError(f"not a concrete key expression: {key!r}")
        cid = self._writer.register_channel(
            topic=key, message_encoding=MESSAGE_ENCODING, schema_id=self._schema_id(type_), metadata={}
        )
        self._channels[key] = (cid, tag)
        return cid

    def write(self, key: str, msg: Message, *, log_time_ns: int) -> None:
        """Record ``msg`` as received on ``key`` at ``log_time_ns``; publish time = ``msg.stamp_ns``."""
        self.write_payload(
            key, encode(msg), type(msg), log_time_ns=log_time_ns, publish_time_ns=msg.stamp_ns, seq=msg.seq
        )

    def write_payload(
        self,
        key: str,
        payload: bytes,
        type_: type[Message],
        *,
        log_time_ns: int,
        publish_time_ns: int,
        seq: int = 0,
    ) -> None:
        """Record wire bytes already encoded (the recorder service stores what zenoh delivered, unchanged)."""
        if self._closed:
            raise RecordingError("the recording is closed")
        if log_time_ns < 0 or publish_time_ns < 0:
            raise RecordingError(f"{key}: negative time (log {log_time_ns}, publish {publish_time_ns})")
        cid = self._channel_id(key, type_)
        self._writer.add_message(
            channel_id=cid,
            log_time=log_time_ns,
            data=payload,
            publish_time=publish_time_ns,
            sequence=seq & 0xFFFFFFFF,
        )
        self.count += 1

    def flush(self) -> None:
        """End the chunk in progress and push everything to the OS (a reader of a cut-off file gets it)."""
        if not self._closed:
            self._writer.flush()  # type: ignore[no-untyped-call]

    @property
    def bytes_written(self) -> int:
        return self._stream.tell()

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """Add a metadata record (session description: scenario, parameters, versions)."""
        bad = [k for k, v in data.items() if not isinstance(k, str) or not isinstance(v, str)]
        if bad:
            raise RecordingError(f"metadata {name!r}: keys and values must be strings ({bad})")
        self._writer.add_metadata(name, dict(data))

    def close(self) -> None:
        """Write the summary and footer; the stream (if owned) is closed even when that fails (full disk)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
        finally:
            if self._own:
                self._stream.close()

    def abort(self) -> None:
        """Give up a recording whose stream failed (full disk): close it without a summary, never raise. The
        file stays readable up to its last complete chunk (:func:`read_messages` with ``recover``)."""
        self._closed = True
        if self._own:
            with contextlib.suppress(OSError, ValueError):
                self._stream.close()  # a buffered stream flushes what it holds: on a full disk that fails too

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


# ------------------------------------------------------------------------------------------------ reading


@dataclass(frozen=True, slots=True)
class Recorded:
    """One recorded message: its key, receive and source stamps [ns] and the typed message."""

    key: str
    log_time_ns: int
    publish_time_ns: int
    message: AnyMessage


@dataclass(frozen=True, slots=True)
class Undecodable:
    """A recorded payload that is not a valid message of its channel's type (``kind``: msgpack/schema/range)."""

    key: str
    log_time_ns: int
    kind: str
    detail: str


@dataclass(frozen=True)
class ChannelInfo:
    key: str
    schema: str
    message_encoding: str
    count: int


@dataclass(frozen=True)
class RecordingInfo:
    """What a recording holds: its channels (by key), time span [ns], message count, metadata, compression."""

    channels: dict[str, ChannelInfo]
    start_ns: int
    end_ns: int
    count: int
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    compression: tuple[str, ...] = ()


class _Decoded(msgspec.Struct, frozen=True):
    ok: AnyMessage | None
    error: DecodeError | None


class _MsgpackFactory(DecoderFactory):
    """mcap decoder factory: msgpack payloads decoded (typed, validated) by the stack's codec."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if message_encoding != MESSAGE_ENCODING:
            return None
        expected = schema.name if schema is not None else None

        def decode(data: bytes) -> _Decoded:
            try:
                msg = decode_any(data)
            except DecodeError as err:
                return _Decoded(None, err)
            tag = tag_of(type(msg))
            if expected is not None and tag != expected:
                return _Decoded(None, DecodeError("schema", f"a {tag} message", expected=expected))
            return _Decoded(msg, None)

        return decode


def _open(path: str | os.PathLike[str]) -> IO[bytes]:
    try:
        return open(path, "rb")  # closed by the callers' with blocks
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror or exc}") from exc


def read_messages(
    path: str | os.PathLike[str],
    *,
    keys: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    strict: bool = True,
    recover: bool = True,
) -> Iterator[Recorded | Undecodable]:
    """The recording's messages in log-time order, typed (optionally only ``keys``, in [start_ns, end_ns)).

    A payload that does not decode raises :class:`RecordingError` naming key and log time (``strict``), or
    is yielded as :class:`Undecodable` (``strict=False``). A file cut short (the recorder killed: no summary
    and footer, a partial last chunk) is read record by record up to its last complete chunk (``recover``);
    :func:`is_complete` tells whether a file was closed properly.
    """
    topics = None if keys is None else list(keys)
    with _open(path) as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise RecordingError(f"{path}: not a readable MCAP recording: no MCAP magic at the start")
        f.seek(0)
        seeking = recover is False or is_complete(path)
        try:
            if seeking:
                reader: Any = make_reader(f, decoder_factories=[_MsgpackFactory()])
            else:
                reader = NonSeekingReader(f, decoder_factories=[_MsgpackFactory()])
            # a cut-off file is read in file order (the recorder writes in receive order): sorting would
            # need the whole file, the cut tail included
            it = reader.iter_decoded_messages(
                topics=topics, starting_at=start_ns, ending_before=end_ns, log_time_order=seeking
            )
            while True:
                try:
                    _schema, channel, message, decoded = next(it)
                except StopIteration:
                    return
                except (McapError, ValueError, EOFError, struct.error):
                    if seeking:
                        raise
                    return  # the cut-off tail of a recording that was not closed
                d: _Decoded = decoded
                if d.ok is not None:
                    yield Recorded(channel.topic, message.log_time, message.publish_time, d.ok)
                    continue
                assert d.error is not None
                if strict:
                    raise RecordingError(
                        f"{path}: {channel.topic} at log time {message.log_time} ns: {d.error}"
                    ) from None
                yield Undecodable(channel.topic, message.log_time, d.error.kind, d.error.detail)
        except RecordingError:
            raise
        except (McapError, ValueError, EOFError, struct.error) as exc:
            raise RecordingError(f"{path}: not a readable MCAP recording: {exc}") from exc


def is_complete(path: str | os.PathLike[str]) -> bool:
    """Whether the file ends with the MCAP footer and magic (it was closed, not cut off)."""
    magic = MAGIC
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            if size < 2 * len(magic) + 29:
                return False
            f.seek(size - len(magic))
            return f.read(len(magic)) == magic
    except OSError:
        return False


def recording_info(path: str | os.PathLike[str]) -> RecordingInfo:
    """Channels, counts, time span and metadata of a recording (from its summary section)."""
    with _open(path) as f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except (McapError, ValueError, EOFError, struct.error) as exc:
            raise RecordingError(f"{path}: not a readable MCAP recording: {exc}") from exc
        if summary is None or summary.statistics is None:
            raise RecordingError(f"{path}: the recording has no summary (not closed properly?)")
        st = summary.statistics
        channels: dict[str, ChannelInfo] = {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            channels[ch.topic] = ChannelInfo(
                key=ch.topic,
                schema=schema.name if schema is not None else "",
                message_encoding=ch.message_encoding,
                count=st.channel_message_counts.get(cid, 0),
            )
        compression = tuple(sorted({c.compression or "none" for c in summary.chunk_indexes}))
        return RecordingInfo(
            channels=channels,
            start_ns=st.message_start_time,
            end_ns=st.message_end_time,
            count=st.message_count,
            metadata=metadata,
            compression=compression,
        )


def message_type(tag: str) -> type[Message]:
    """The message type of a schema name (tag), e.g. ``"Imu/1"``."""
    try:
        return _TYPES_BY_TAG[tag]
    except KeyError:
        raise RecordingError(f"unknown message tag {tag!r}") from None
