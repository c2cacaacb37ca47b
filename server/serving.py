"""How ``suctionboard serve`` runs uvicorn against slow and oversized clients.

- a header timeout: a connection must deliver complete request headers within
  ``settings.http_header_timeout`` seconds of connecting (or of starting its next request),
  else it is closed (uvicorn has no such timer: half-open sockets were held forever);
- a header size cap (:data:`MAX_HEADER_BYTES`): larger request heads get 431 and are closed;
- keep-alive timeout and a concurrency limit (uvicorn's ``timeout_keep_alive`` and
  ``limit_concurrency``: beyond it new requests get 503);
- body timeouts are enforced while streaming uploads (``server.uploads``).

Durations in seconds, sizes in bytes.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

from server.settings import Settings

MAX_HEADER_BYTES = 64 * 1024


from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol  # noqa: E402 -- imported after the header limit it is configured with


class GuardedHttpToolsProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol plus a header deadline (``settings.http_header_timeout``, read
    from the environment of the serving process) and a header size cap (:data:`MAX_HEADER_BYTES`).
    Module-level so ``--workers N`` can import it by name in each process."""

    header_timeout: float | None = None  # seconds; None -> settings
    max_header_bytes = MAX_HEADER_BYTES
    _header_timer: asyncio.TimerHandle | None = None
    _header_bytes = 0
    _awaiting_headers = True

    @classmethod
    def _timeout(cls) -> float:
        if cls.header_timeout is None:
            from server.settings import get_settings

            cls.header_timeout = float(get_settings().http_header_timeout)
        return cls.header_timeout

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm()

    def _arm(self) -> None:
        self._awaiting_headers, self._header_bytes = True, 0
        if self._header_timer is None:
            self._header_timer = self.loop.call_later(self._timeout(), self._header_deadline)

    def _disarm(self) -> None:
        self._awaiting_headers = False
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _header_deadline(self) -> None:
        self._header_timer = None
        if self._awaiting_headers and not self.transport.is_closing():
            self.transport.close()

    def data_received(self, data: bytes) -> None:
        if self._awaiting_headers:  # bytes up to the blank line ending the head (the body is not counted)
            end = data.find(b"\r\n\r\n")
            self._header_bytes += len(data) if end < 0 else end
            if self._header_bytes > self.max_header_bytes:
                self.transport.write(b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-length: 0\r\n"
                                     b"connection: close\r\n\r\n")
                self._disarm()
                self.transport.close()
                return
        super().data_received(data)

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._arm()

    def on_headers_complete(self) -> None:
        self._disarm()
        super().on_headers_complete()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)


def uvicorn_options(settings: Settings) -> dict[str, Any]:
    """Keyword arguments of ``uvicorn.run`` for ``settings`` (timeouts, limits, protocol, proxies).

    Forwarded headers are believed only from ``settings.trusted_proxies`` (none by default: uvicorn's
    own default would trust 127.0.0.1, so any local process could pick its address)."""
    proxies = settings.trusted_proxies
    return {
        "timeout_keep_alive": int(settings.http_keep_alive_timeout),
        "limit_concurrency": int(settings.http_limit_concurrency),
        "http": "server.serving:GuardedHttpToolsProtocol",
        "h11_max_incomplete_event_size": MAX_HEADER_BYTES,
        "proxy_headers": bool(proxies),
        "forwarded_allow_ips": proxies or None,
    }


def sweep_incoming(directory: Path) -> int:
    """Delete stale ``*.part`` upload files left by a crash (call before serving); returns the count."""
    removed = 0
    if directory.is_dir():
        for part in directory.glob("*.part"):
            try:
                part.unlink()
                removed += 1
            except OSError:
                pass
    return removed
