"""Name -> class registries: data sources, calibration methods and labeling methods plug in here.

The command line builds its choices from these registries, so a new source or method is one class
with a ``name`` and the ``register`` decorator.
"""

from __future__ import annotations

from caal.errors import CaalError


class Registry:
    """An ordered mapping of names (and aliases) to classes.

    Parameters
    ----------
    what : str
        What the entries are, for error messages ("data source", "calibration method", ...).
    """

    def __init__(self, what: str):
        self.what = what
        self._entries: dict[str, type] = {}
        self._aliases: dict[str, str] = {}

    def register(self, cls: type) -> type:
        """Class decorator: register ``cls`` under ``cls.name`` and every name in ``cls.aliases``."""
        name = cls.name
        if name in self._entries or name in self._aliases:
            raise ValueError(f"{self.what} {name!r} is registered twice")
        self._entries[name] = cls
        for alias in getattr(cls, "aliases", ()):
            self._aliases[alias] = name
        return cls

    def names(self) -> list[str]:
        """Registered names in registration order (aliases excluded)."""
        return list(self._entries)

    def choices(self) -> list[str]:
        """Names and aliases, for a command-line ``choices=``."""
        return list(self._entries) + list(self._aliases)

    def get(self, name: str) -> type:
        """The class registered as ``name`` (or an alias of it); CaalError naming the known ones."""
        name = self._aliases.get(name, name)
        if name not in self._entries:
            raise CaalError(f"unknown {self.what} {name!r} (known: {', '.join(self.names())})")
        return self._entries[name]

    def items(self):
        return self._entries.items()

    def __contains__(self, name: str) -> bool:
        return name in self._entries or name in self._aliases
