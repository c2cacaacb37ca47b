"""Where the browser may be sent after logging in: ``?next=`` must stay on this site.

Browsers parse a URL more loosely than it looks: tab, CR and LF are removed anywhere, leading and
trailing C0 controls and spaces are dropped, and a backslash counts as a slash in http(s) URLs, so
``/\\evil.example/`` and ``/<TAB>/evil.example/`` both mean ``//evil.example/`` (another host).
:func:`safe_next` applies those rules first and accepts only a path on this origin (one leading
slash, no scheme, no host, no dot or empty path segment); anything else becomes ``/``. ``static/js/auth.js`` checks again with
the browser's own parser (``new URL(next, location.origin).origin``) before it navigates.
"""

from __future__ import annotations

from urllib.parse import unquote, urlsplit

#: where a log-in goes when no ``next`` is given
DEFAULT_NEXT = "/my-submissions"
#: where a log-in goes when ``next`` is unsafe or unparsable
FALLBACK = "/"
MAX_NEXT_CHARS = 2048


def safe_next(raw: str | None, default: str = DEFAULT_NEXT) -> str:
    """``raw`` as the browser would read it when it is a path on this origin; ``default`` when
    missing; :data:`FALLBACK` when it would leave the site (or is too long to be a page of it)."""
    if raw is None or raw == "":
        return default
    if len(raw) > MAX_NEXT_CHARS:
        return FALLBACK
    value = raw.strip("".join(chr(c) for c in range(0x21)))  # C0 controls and space, both ends
    value = value.replace("\t", "").replace("\n", "").replace("\r", "").replace("\\", "/")
    if not value.startswith("/") or value.startswith("//"):
        return FALLBACK
    if any(ord(c) < 0x20 or ord(c) == 0x7F for c in value):
        return FALLBACK
    try:
        parts = urlsplit(value)
    except ValueError:
        return FALLBACK
    if parts.scheme or parts.netloc:
        return FALLBACK
    # dot segments ("/.//host", "/%2e//host") resolve to "//host" in the browser: a page of this
    # site never needs them, nor an empty segment
    if "//" in parts.path or any(unquote(seg) in (".", "..") for seg in parts.path.split("/")):
        return FALLBACK
    return value
