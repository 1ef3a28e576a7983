"""Credentials out of everything goalassign writes: URLs with their secrets masked.

An endpoint may carry credentials in its URL: user info
(``http://user:sk-...@host/v1``) or a query parameter (``?api_key=sk-...``).
:func:`mask_url` replaces them with :data:`MASK` and leaves every other part
of the URL exactly as written, so a URL without credentials is unchanged (and
so are the fingerprints of strategies that never had any). Every URL that
reaches a results store, a fingerprint, a call record, a log line or an export
goes through it; two keys for the same endpoint then give the same
fingerprint and share one cache. :func:`mask_text` does the same for every URL
inside free text (an error message), and :func:`mask_data` for every string in
JSON-like data.

The real URL is only ever handed to the HTTP client. API keys read from
environment variables (``api_key_env``) are never written anywhere.
"""

from __future__ import annotations

import re
from typing import Any
from urllib.parse import SplitResult, urlsplit, urlunsplit

#: What a secret is replaced with.
MASK = "***"

#: Query parameters whose values are credentials (matched case-insensitively, ignoring - and _).
SECRET_PARAMS = frozenset({
    "key", "apikey", "apitoken", "token", "accesstoken", "authtoken", "auth", "authorization", "secret",
    "clientsecret", "password", "passwd", "pwd", "pass", "sig", "signature", "sessiontoken", "credential",
    "credentials", "bearer", "jwt", "code",
})

_URL_IN_TEXT = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*://[^\s\"'<>]+")


def _secret_param(name: str) -> bool:
    n = name.lower().replace("-", "").replace("_", "")
    return n in SECRET_PARAMS or n.endswith(("key", "token", "secret", "password"))


def mask_url(url: str) -> str:
    """``url`` with its user info and the values of key-like query parameters replaced by ``***``.

    ``http://user:sk-1@host:8080/v1?api_key=sk-2&x=1`` becomes
    ``http://***@host:8080/v1?api_key=***&x=1``. A URL with no credentials is returned
    unchanged, character for character; a string that does not parse as a URL is
    returned unchanged too.
    """
    if "@" not in url and "?" not in url and "#" not in url:
        return url  # fast path: nothing that can hold a secret
    try:
        parts = urlsplit(url)
        netloc = parts.netloc
        if "@" in netloc:
            netloc = MASK + "@" + netloc.rpartition("@")[2]
        query = _mask_query(parts.query)
        fragment = _mask_query(parts.fragment) if "=" in parts.fragment else parts.fragment
    except ValueError:
        return url
    if (netloc, query, fragment) == (parts.netloc, parts.query, parts.fragment):
        return url
    return urlunsplit(SplitResult(parts.scheme, netloc, parts.path, query, fragment))


def _mask_query(query: str) -> str:
    if not query:
        return query
    out = []
    for item in query.split("&"):
        name, eq, value = item.partition("=")
        out.append(f"{name}={MASK}" if eq and value and _secret_param(name) else item)
    return "&".join(out)


def mask_text(text: str) -> str:
    """``text`` with every URL in it passed through :func:`mask_url`."""
    if "://" not in text:
        return text
    def one(m: re.Match[str]) -> str:
        url = m.group(0)
        core = url.rstrip(".,;:!?)]}")  # punctuation after a URL in a sentence is not part of it
        return mask_url(core) + url[len(core):]

    return _URL_IN_TEXT.sub(one, text)


def mask_data(value: Any) -> Any:
    """A copy of JSON-like ``value`` (dicts, lists, strings) with every URL in every string masked."""
    if isinstance(value, str):
        return mask_text(value)
    if isinstance(value, dict):
        return {k: mask_data(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [mask_data(v) for v in value]
    return value
