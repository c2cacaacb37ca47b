"""Stream an upload to a temporary file: chunked, hashed (SHA-256) and size-limited while streaming.

Two request shapes are accepted by ``receive_upload``:

- ``multipart/form-data`` with a ``file`` part (the archive) and small text fields, parsed
  incrementally with python-multipart's ``MultipartParser`` over ``request.stream()``;
- a raw body (``application/zip``, ``application/x-tar``, ``application/gzip``,
  ``application/octet-stream``) with the metadata in the query string.

The archive never sits whole in memory. Exceeding ``max_bytes`` raises ``UploadError(413)`` as
soon as it happens; on any error the temporary file is removed.

Nothing here blocks the event loop on the disk: the body is gathered in batches of up to
:data:`WRITE_BATCH` bytes (or what arrived within :data:`WRITE_BATCH_DELAY` s) and each batch is parsed, hashed and written in a worker thread
(``anyio.to_thread.run_sync``), as are the file's creation, fsync and removal. Only the reading
of the request stream (and its time limits) runs on the loop.
"""

from __future__ import annotations

import asyncio
import functools
import hashlib
import os
import time
import uuid
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path

from anyio import to_thread
from python_multipart.multipart import MultipartParser, parse_options_header

FILE_FIELD = "file"
MAX_FIELD_BYTES = 64 * 1024
MAX_FIELDS = 32
#: bytes of request body gathered before one hand-off to a thread (parse + hash + write)
WRITE_BATCH = 1 << 20
#: ... or what arrived within this many seconds, whichever comes first
WRITE_BATCH_DELAY = 0.5
RAW_TYPES = frozenset({
    "application/zip", "application/x-zip-compressed", "application/x-tar", "application/gzip",
    "application/x-gzip", "application/x-gtar", "application/octet-stream",
})


class UploadError(Exception):
    """The upload itself is refused (``status_code``: 400, 408, 411, 413, 415)."""

    def __init__(self, status_code: int, message: str) -> None:
        super().__init__(message)
        self.status_code = status_code
        self.message = message


@dataclass(frozen=True)
class BodyLimits:
    """Time limits of a request body, seconds (``min_rate`` in bytes/s, averaged since the start and
    enforced once ``rate_grace`` seconds have passed; 0 disables it)."""

    idle_timeout: float = 30.0
    max_seconds: float = 3600.0
    min_rate: int = 16 * 1024
    rate_grace: float = 30.0


async def guarded_stream(stream: AsyncIterator[bytes], limits: BodyLimits) -> AsyncIterator[bytes]:
    """``stream`` with :class:`BodyLimits` enforced: ``UploadError(408)`` when a chunk takes longer
    than ``idle_timeout``, the body longer than ``max_seconds``, or the average rate falls below
    ``min_rate`` after ``rate_grace``."""
    it = stream.__aiter__()
    start = time.monotonic()
    received = 0
    while True:
        elapsed = time.monotonic() - start
        left = limits.max_seconds - elapsed
        if left <= 0:
            raise UploadError(408, f"upload took longer than {limits.max_seconds:g} s")
        try:
            chunk = await asyncio.wait_for(it.__anext__(), timeout=min(limits.idle_timeout, left))
        except StopAsyncIteration:
            return
        except TimeoutError:
            raise UploadError(408, f"no upload data for {min(limits.idle_timeout, left):g} s (or the upload took longer "
                                   f"than {limits.max_seconds:g} s)") from None
        received += len(chunk)
        elapsed = time.monotonic() - start
        if limits.min_rate and elapsed > limits.rate_grace and received < limits.min_rate * elapsed:
            raise UploadError(408, f"upload slower than the minimum of {limits.min_rate} bytes/s "
                                   f"({received} bytes in {elapsed:.0f} s)")
        yield chunk


async def batched(stream: AsyncIterator[bytes], size: int = WRITE_BATCH,
                  max_delay: float = WRITE_BATCH_DELAY) -> AsyncIterator[bytes]:
    """``stream``'s bytes regrouped into pieces of at least ``size`` bytes, or fewer once the oldest
    byte held has waited ``max_delay`` seconds (a slow upload still reaches the disk as it comes);
    the last piece may be shorter."""
    buf = bytearray()
    since = 0.0
    async for chunk in stream:
        if chunk:
            if not buf:
                since = time.monotonic()
            buf += chunk
            if len(buf) >= size or time.monotonic() - since >= max_delay:
                yield bytes(buf)
                buf.clear()
    if buf:
        yield bytes(buf)


async def _in_thread(fn, *args) -> None:
    """``fn(*args)`` in a worker thread (disk writes, hashing, fsync: never on the event loop)."""
    await to_thread.run_sync(functools.partial(fn, *args))


@dataclass
class ReceivedUpload:
    """A streamed upload: archive at ``path`` (temporary), its SHA-256 hex and size in bytes."""

    path: Path
    sha256: str
    size_bytes: int
    filename: str | None
    fields: dict[str, str] = field(default_factory=dict)

    def discard(self) -> None:
        self.path.unlink(missing_ok=True)


class _Sink:
    """Temporary file + running hash + size limit."""

    def __init__(self, directory: Path, max_bytes: int) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.path = directory / f"{uuid.uuid4().hex}.part"
        self.fh = open(self.path, "wb")
        self.hash = hashlib.sha256()
        self.size = 0
        self.max_bytes = max_bytes

    def write(self, data: bytes | memoryview) -> None:
        self.size += len(data)
        if self.size > self.max_bytes:
            raise UploadError(413, f"upload larger than the limit of {self.max_bytes} bytes")
        self.hash.update(data)
        self.fh.write(data)

    def close(self) -> None:
        if not self.fh.closed:
            self.fh.flush()
            os.fsync(self.fh.fileno())
            self.fh.close()

    def abort(self) -> None:
        if not self.fh.closed:
            self.fh.close()
        self.path.unlink(missing_ok=True)


class _MultipartState:
    """Callbacks for ``MultipartParser``: routes the ``file`` part to a sink, buffers text fields."""

    def __init__(self, directory: Path, max_bytes: int) -> None:
        self.directory, self.max_bytes = directory, max_bytes
        self.fields: dict[str, str] = {}
        self.sink: _Sink | None = None
        self.filename: str | None = None
        self._header_field = bytearray()
        self._header_value = bytearray()
        self._headers: dict[str, bytes] = {}
        self._name: str | None = None
        self._is_file = False
        self._buf = bytearray()
        self._parts = 0
        self.finished = False

    # header callbacks
    def on_part_begin(self) -> None:
        self._headers, self._name, self._is_file, self._buf = {}, None, False, bytearray()
        self._parts += 1
        if self._parts > MAX_FIELDS:
            raise UploadError(400, f"too many form fields (more than {MAX_FIELDS})")

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._header_field += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._header_value += data[start:end]

    def on_header_end(self) -> None:
        self._headers[bytes(self._header_field).decode("latin-1").lower()] = bytes(self._header_value)
        self._header_field, self._header_value = bytearray(), bytearray()

    def on_headers_finished(self) -> None:
        disposition = self._headers.get("content-disposition", b"")
        _kind, params = parse_options_header(disposition)
        name = params.get(b"name")
        if name is None:
            raise UploadError(400, "multipart part without a name in Content-Disposition")
        self._name = name.decode("utf-8", "replace")
        if self._name == FILE_FIELD:
            if self.sink is not None:
                raise UploadError(400, "more than one 'file' part")
            self._is_file = True
            fname = params.get(b"filename")
            self.filename = fname.decode("utf-8", "replace") if fname is not None else None
            self.sink = _Sink(self.directory, self.max_bytes)

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        if self._is_file:
            assert self.sink is not None
            self.sink.write(memoryview(data)[start:end])
        else:
            self._buf += data[start:end]
            if len(self._buf) > MAX_FIELD_BYTES:
                raise UploadError(413, f"form field {self._name!r} longer than {MAX_FIELD_BYTES} bytes")

    def on_part_end(self) -> None:
        if not self._is_file and self._name is not None:
            self.fields[self._name] = self._buf.decode("utf-8", "replace")

    def on_end(self) -> None:
        self.finished = True

    def callbacks(self) -> dict:
        return {name: getattr(self, name) for name in (
            "on_part_begin", "on_header_field", "on_header_value", "on_header_end", "on_headers_finished",
            "on_part_data", "on_part_end", "on_end")}


async def receive_upload(
    stream: AsyncIterator[bytes], content_type: str | None, content_length: str | None, *,
    directory: Path, max_bytes: int, query_fields: dict[str, str] | None = None,
    body_limits: BodyLimits | None = None,
) -> ReceivedUpload:
    """Stream the request body into ``directory`` and return the archive + form fields.

    ``query_fields`` are used as the metadata of a raw-body upload (multipart form fields win).
    ``body_limits`` (default :class:`BodyLimits`) bound how slowly and how long the body may arrive.
    """
    stream = guarded_stream(stream, body_limits or BodyLimits())
    if content_length is not None:
        try:
            declared = int(content_length)
        except ValueError:
            raise UploadError(400, "invalid Content-Length header") from None
        if declared > max_bytes + MAX_FIELDS * MAX_FIELD_BYTES:
            raise UploadError(413, f"upload of {declared} bytes is larger than the limit of {max_bytes} bytes")
    kind, params = parse_options_header(content_type or "")
    kind_s = kind.decode("latin-1").lower()
    if kind_s == "multipart/form-data":
        boundary = params.get(b"boundary")
        if not boundary:
            raise UploadError(400, "multipart/form-data without a boundary")
        state = _MultipartState(directory, max_bytes)
        try:
            parser = MultipartParser(boundary, state.callbacks())  # type: ignore[arg-type]
            async for piece in batched(stream):  # the callbacks write the file part: in a thread
                await _in_thread(parser.write, piece)
            await _in_thread(parser.finalize)
            if state.sink is None:
                raise UploadError(400, "missing the 'file' part (the archive) in the multipart form")
            if not state.finished:
                raise UploadError(400, "truncated multipart body")
            await _in_thread(state.sink.close)  # fsync off the event loop
        except UploadError:
            if state.sink is not None:
                await _in_thread(state.sink.abort)
            raise
        except Exception as exc:  # noqa: BLE001 -- python-multipart raises its own errors on malformed bodies
            if state.sink is not None:
                await _in_thread(state.sink.abort)
            raise UploadError(400, f"malformed multipart body: {exc}") from None
        except BaseException:  # cancelled (client gone): nothing may be awaited any more
            if state.sink is not None:
                state.sink.abort()
            raise
        fields = {**(query_fields or {}), **state.fields}
        return ReceivedUpload(state.sink.path, state.sink.hash.hexdigest(), state.sink.size, state.filename, fields)
    if kind_s in RAW_TYPES:
        sink: _Sink = await to_thread.run_sync(_Sink, directory, max_bytes)
        try:
            async for piece in batched(stream):
                await _in_thread(sink.write, piece)
            await _in_thread(sink.close)
        except Exception:
            await _in_thread(sink.abort)
            raise
        except BaseException:  # cancelled (client gone): nothing may be awaited any more
            sink.abort()
            raise
        return ReceivedUpload(sink.path, sink.hash.hexdigest(), sink.size, None, dict(query_fields or {}))
    raise UploadError(415, (
        f"unsupported Content-Type {kind_s or '(none)'!r}: send multipart/form-data with a 'file' part, "
        "or the raw archive as application/zip, application/x-tar, application/gzip or application/octet-stream"))
