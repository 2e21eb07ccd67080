"""Named registries for frontends and passes, with entry-point plugins.

Third-party packages add frontends through the entry-point group ``nn2mip.frontends``
(passes through ``nn2mip.passes``, model classes through ``nn2mip.models``). In the
plugin's ``pyproject.toml``::

    [project.entry-points."nn2mip.frontends"]
    my_frontend = "my_package.frontend"      # a module (or object) with name/accepts/lower

Plugins load on the first lookup, after the built-ins, so built-ins keep priority in
:func:`nn2mip.lower`'s "first frontend that accepts the model" search. A name registered
twice is an error, never a silent override: the message names both providers. A plugin
that fails to import is an error naming the plugin, its distribution and the cause;
the environment variable ``NN2MIP_DISABLE_PLUGINS`` (``all``, or a comma list of
entry-point names) skips plugins, e.g. to work around a broken one.
"""

from __future__ import annotations

import importlib
import os
from importlib.metadata import entry_points

from nn2mip.errors import RegistryError

DISABLE_ENV = "NN2MIP_DISABLE_PLUGINS"


def _dist_label(ep) -> str:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return f"entry point {ep.name} = {ep.value}"
    return f"entry point {ep.name} = {ep.value} (distribution {dist.name} {dist.version})"


class Registry:
    """A name -> object mapping that loads entry-point plugins on first use.

    Args:
        kind: what the items are, for messages ("frontend").
        group: the entry-point group plugins register under.
        builtins: a module to import before plugins load, so built-in items exist first.
    """

    def __init__(self, kind: str, group: str, builtins: str | None = None):
        self.kind = kind
        self.group = group
        self.builtins = builtins
        self._items: dict[str, object] = {}
        self._origin: dict[str, str] = {}
        self._from_plugins: set[str] = set()
        self._plugins_loaded = False
        self._loading = False

    def register(self, name: str, obj, origin: str = "nn2mip"):
        """Add ``obj`` under ``name``; a different object under a taken name is a RegistryError."""
        if name in self._items and self._items[name] is not obj:
            raise RegistryError(f"duplicate {self.kind} name {name!r}: provided by {self._origin[name]} "
                                f"and by {origin}; rename one of them (or uninstall one package)")
        self._items[name] = obj
        self._origin[name] = origin
        return obj

    def origin(self, name: str) -> str:
        """Who provided ``name`` ("nn2mip", a module path, or an entry point and its distribution)."""
        self.load_plugins()
        return self._origin[name]

    # ------------------------------------------------------------------ plugins
    def load_plugins(self) -> None:
        """Load the entry-point plugins of this registry's group (once)."""
        if self._plugins_loaded or self._loading:
            return
        self._loading = True  # a plugin that imports nn2mip must not recurse into loading
        try:
            if self.builtins:
                importlib.import_module(self.builtins)
            disabled = {s.strip() for s in os.environ.get(DISABLE_ENV, "").split(",") if s.strip()}
            if "all" in disabled or "1" in disabled:
                self._plugins_loaded = True
                return
            failures = []
            for ep in sorted(entry_points(group=self.group), key=lambda e: e.name):
                if ep.name in disabled:
                    continue
                try:
                    obj = ep.load()
                except Exception as exc:  # collect them all, then report
                    failures.append(f"  {_dist_label(ep)}: {type(exc).__name__}: {exc}")
                    continue
                self.register(ep.name, obj, origin=_dist_label(ep))
                self._from_plugins.add(ep.name)
            self._plugins_loaded = True
            if failures:
                raise RegistryError(
                    f"{len(failures)} {self.kind} plugin(s) of entry-point group {self.group!r} failed to "
                    "load:\n" + "\n".join(failures) + f"\nFix or uninstall the package, or skip it with "
                    f"{DISABLE_ENV}=<entry point name> (or =all).")
        except RegistryError:
            # a duplicate or broken plugin: keep failing on every lookup until fixed, never half-loaded
            self._unregister_plugins()
            self._plugins_loaded = False
            raise
        finally:
            self._loading = False

    def _unregister_plugins(self) -> None:
        for name in self._from_plugins:
            self._items.pop(name, None)
            self._origin.pop(name, None)
        self._from_plugins.clear()

    def reload_plugins(self) -> None:
        """Forget the plugins loaded so far and load the group again (after ``sys.path`` changed)."""
        self._unregister_plugins()
        self._plugins_loaded = False
        self.load_plugins()

    def reset_plugins(self) -> None:
        """Forget the loaded plugins; they load again on the next lookup."""
        self._unregister_plugins()
        self._plugins_loaded = False

    # ------------------------------------------------------------------ lookups
    def get(self, name: str):
        """The item called ``name``; RegistryError listing the known names otherwise."""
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


frontends = Registry("frontend", "nn2mip.frontends", builtins="nn2mip.frontends")
passes = Registry("pass", "nn2mip.passes", builtins="nn2mip.passes")
