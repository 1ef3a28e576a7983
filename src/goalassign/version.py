"""The package's version, read from its installed metadata, without importing the package root.

``from goalassign.version import __version__`` (or ``version()``) gives the
installed distribution's version (``importlib.metadata``), or :data:`FALLBACK`
in a source tree that was never installed; ``tests/test_layering.py`` keeps
:data:`FALLBACK` equal to ``pyproject.toml``'s version. ``goalassign.__version__``
is the same string.

The metadata is read on first use, not on import: importing
``importlib.metadata`` costs more than a bare interpreter's start, and only a
store's ``runs`` row and ``goalassign --version`` need the version.
"""

from __future__ import annotations

import functools

__all__ = ["FALLBACK", "version"]  # and __version__, through __getattr__

#: The version of an uninstalled source tree (``pyproject.toml``'s ``version``).
FALLBACK = "0.1.0"


@functools.cache
def version() -> str:
    """The installed distribution's version, or :data:`FALLBACK` when it is not installed."""
    from importlib import metadata

    try:
        return metadata.version("goalassign")
    except metadata.PackageNotFoundError:
        return FALLBACK


def __getattr__(name: str) -> str:
    """``__version__``, read on first use (PEP 562)."""
    if name == "__version__":
        return version()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
