"""Data sources: one reader per format, all yielding :mod:`caal.model` types, in one registry.

``open_source(path, fmt)`` opens a source by name, or finds the one whose layout ``path`` has.
"""

from __future__ import annotations

from pathlib import Path

from caal.errors import CaalError
from caal.registry import Registry

SOURCES = Registry("data source")


def _load_builtin_sources() -> None:
    # registration happens on import; the modules import this package for SOURCES
    # registration order is the order users see: the user's own recordings first, then the data sets
    import caal.sources.folder  # noqa: F401
    import caal.sources.rosbag  # noqa: F401
    import caal.sources.vod  # noqa: F401
    import caal.sources.astyx  # noqa: F401
    import caal.sources.aimotive  # noqa: F401


def source_names() -> list[str]:
    _load_builtin_sources()
    return SOURCES.choices()


def open_source(path: str | Path, fmt: str | None = None, options=None):
    """Open ``path`` as the source named ``fmt``, or detect which one it is.

    Raises
    ------
    CaalError
        When ``fmt`` is unknown, ``path`` is missing, or detection finds no source or several.
    """
    _load_builtin_sources()
    path = Path(path)
    if fmt is not None:
        return SOURCES.get(fmt)(path, options)
    if not path.exists():
        raise CaalError("not found", path)
    matches = [cls for _, cls in SOURCES.items() if cls.detect(path)]
    if not matches:
        raise CaalError(f"cannot tell what this is (known formats: {', '.join(SOURCES.names())}); pass --format", path)
    if len(matches) > 1:
        raise CaalError(f"this could be {' or '.join(m.name for m in matches)}; pass --format", path)
    return matches[0](path, options)
