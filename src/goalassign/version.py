"""The package's version, read from its installed metadata, without importing the package root.

Library modules that record the version (a store's ``runs`` row, the CLI's
``--version``) import :data:`__version__` from here; ``goalassign.__version__``
is the same string. A source tree that was never installed (no metadata) gets
:data:`FALLBACK`, which ``tests/test_layering.py`` keeps equal to ``pyproject.toml``'s version.
"""

from __future__ import annotations

from importlib import metadata

__all__ = ["FALLBACK", "__version__"]

#: The version of an uninstalled source tree (``pyproject.toml``'s ``version``).
FALLBACK = "0.1.0"


def _installed_version() -> str:
    """The installed distribution's version, or :data:`FALLBACK` when it is not installed."""
    try:
        return metadata.version("goalassign")
    except metadata.PackageNotFoundError:
        return FALLBACK


__version__: str = _installed_version()
