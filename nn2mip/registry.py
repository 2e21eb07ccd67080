"""Named registries for frontends and passes, with entry-point plugins.

Third-party packages add frontends through the entry-point group ``nn2mip.frontends``
(and passes through ``nn2mip.passes``). A name registered twice is an error, never a
silent override: the message names both providers.
"""

from __future__ import annotations

from importlib.metadata import entry_points

from nn2mip.errors import RegistryError


class Registry:
    """A name -> object mapping that loads entry-point plugins on first use."""

    def __init__(self, kind: str, group: str):
        self.kind = kind
        self.group = group
        self._items: dict[str, object] = {}
        self._origin: dict[str, str] = {}
        self._plugins_loaded = False

    def register(self, name: str, obj, origin: str = "nn2mip"):
        if name in self._items and self._items[name] is not obj:
            raise RegistryError(f"duplicate {self.kind} name {name!r}: provided by {self._origin[name]} "
                                f"and by {origin}; rename one of them")
        self._items[name] = obj
        self._origin[name] = origin
        return obj

    def load_plugins(self) -> None:
        if self._plugins_loaded:
            return
        self._plugins_loaded = True
        for ep in entry_points(group=self.group):
            try:
                obj = ep.load()
            except Exception as exc:  # a broken plugin must not hide the others, but is reported
                raise RegistryError(f"{self.kind} plugin {ep.name!r} ({ep.value}) failed to load: {exc}") from exc
            self.register(ep.name, obj, origin=f"entry point {ep.value}")

    def get(self, name: str):
        self.load_plugins()
        if name not in self._items:
            raise RegistryError(f"unknown {self.kind} {name!r}; known: {', '.join(sorted(self._items))}")
        return self._items[name]

    def names(self) -> list[str]:
        self.load_plugins()
        return list(self._items)

    def items(self):
        self.load_plugins()
        return list(self._items.items())

    def __contains__(self, name: str) -> bool:
        self.load_plugins()
        return name in self._items


frontends = Registry("frontend", "nn2mip.frontends")
passes = Registry("pass", "nn2mip.passes")
