"""Named registries for frontends, passes, model classes, tasks and planners, with plugins.

One :class:`Registry` type serves all five. Third-party packages add items through an
entry-point group per registry, in the plugin's ``pyproject.toml``::

    [project.entry-points."nn2mip.frontends"]
    my_frontend = "my_package.frontend"          # a module or object with name/accepts/lower
    [project.entry-points."nn2mip.passes"]
    my_pass = "my_package.passes:MyPass"         # a Pass subclass, options as dataclass fields
    [project.entry-points."nn2mip.models"]
    MyModel = "my_package.models:MyModel"        # a torch module class with config()
    [project.entry-points."nn2mip.tasks"]
    my_task = "my_package.tasks:SPEC"            # an nn2mip.envs.TaskSpec named my_task
    [project.entry-points."nn2mip.planners"]
    my_planner = "my_package.planners:MyPlanner" # cls(model, *, time_budget, seed, state_dim, ...)

Plugins load on the first lookup, after the built-ins, so built-ins keep priority in
:func:`nn2mip.lower`'s "first frontend that accepts the model" search. A name registered
twice is an error, never a silent override: the message names both providers. An unknown
name is an error listing the known ones. A plugin that fails to import is an error naming
the plugin, its distribution and the cause; the environment variable
``NN2MIP_DISABLE_PLUGINS`` (``all``, or a comma list of entry-point names) skips plugins,
e.g. to work around a broken one.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable, Iterator

from nn2mip.errors import RegistryError

DISABLE_ENV = "NN2MIP_DISABLE_PLUGINS"


def _dist_label(ep) -> str:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return f"entry point {ep.name} = {ep.value}"
    return f"entry point {ep.name} = {ep.value} (distribution {dist.name} {dist.version})"


class Registry:
    """A name -> object mapping that loads entry-point plugins on first use.

    Lookups (``get``, ``reg[name]``, ``name in reg``, iteration, ``names``, ``items``) load
    the built-ins and then the plugins first. Iteration follows registration order.

    Args:
        kind: what the items are, for messages ("frontend").
        group: the entry-point group plugins register under.
        builtins: a module to import before plugins load, so built-in items exist first.
        check: ``check(name, obj)`` raises ``TypeError`` (with a message saying what an item
            must be) for an object this registry cannot hold; it guards plugins' entries.
    """

    def __init__(self, kind: str, group: str, builtins: str | None = None,
                 check: Callable[[str, object], None] | None = None):
        self.kind = kind
        self.group = group
        self.builtins = builtins
        self.check = check
        self._items: dict[str, object] = {}
        self._origin: dict[str, str] = {}
        self._aliases: dict[str, str] = {}
        self._from_plugins: set[str] = set()
        self._plugins_loaded = False
        self._loading = False

    def register(self, name: str, obj, origin: str = "nn2mip", aliases=()):
        """Add ``obj`` under ``name`` (and other ``aliases``); a taken name is a RegistryError.

        Registering the same object again under its own name is allowed (a module imported twice).
        """
        if not isinstance(name, str) or not name:
            raise RegistryError(f"{self.kind} names are non-empty strings, got {name!r} from {origin}")
        if self.check is not None:
            try:
                self.check(name, obj)
            except TypeError as exc:
                raise RegistryError(f"{self.kind} {name!r} from {origin} is not usable: {exc}") from None
        taken = self._aliases.get(name, name)
        if taken in self._items and (self._items[taken] is not obj or taken != name):
            raise RegistryError(f"duplicate {self.kind} name {name!r}: provided by {self._origin[taken]} "
                                f"and by {origin}; rename one of them (or uninstall one package)")
        for alias in aliases:
            if (alias in self._items or alias in self._aliases) and self._aliases.get(alias) != name:
                raise RegistryError(f"duplicate {self.kind} name {alias!r} (an alias of {name!r} from "
                                    f"{origin}) is taken by {self._origin[self._aliases.get(alias, alias)]}")
        self._items[name] = obj
        self._origin[name] = origin
        for alias in aliases:
            self._aliases[alias] = name
        return obj

    def origin(self, name: str) -> str:
        """Who provided ``name`` ("nn2mip", a module path, or an entry point and its distribution)."""
        return self._origin[self.resolve(name)]

    # ------------------------------------------------------------------ plugins
    def load_plugins(self) -> None:
        """Import the built-ins, then load the entry-point plugins of this registry's group (once)."""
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
            from importlib.metadata import entry_points  # here: it costs start-up time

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

    def reset_plugins(self) -> None:
        """Forget the loaded plugins; they load again on the next lookup (e.g. after ``sys.path`` changed)."""
        self._unregister_plugins()
        self._plugins_loaded = False

    # ------------------------------------------------------------------ lookups
    def resolve(self, name: str) -> str:
        """The registered name of ``name`` or of its alias; RegistryError listing the known names otherwise."""
        self.load_plugins()
        key = self._aliases.get(name, name) if isinstance(name, str) else name
        if key not in self._items:
            raise RegistryError(f"unknown {self.kind} {name!r}; known: {', '.join(sorted(self._items)) or 'none'}")
        return key

    def get(self, name: str):
        """The item called ``name`` (or an alias of it); RegistryError listing the known names otherwise."""
        return self._items[self.resolve(name)]

    __getitem__ = get

    def names(self) -> list[str]:
        """The registered names (no aliases), in registration order: built-ins first."""
        self.load_plugins()
        return list(self._items)

    def items(self) -> list[tuple[str, object]]:
        self.load_plugins()
        return list(self._items.items())

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self.names())

    def __contains__(self, name) -> bool:
        self.load_plugins()
        return name in self._items or name in self._aliases

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, group={self.group!r}, {len(self._items)} registered)"


def _check_frontend(name, obj):
    missing = [a for a in ("name", "accepts", "lower") if not hasattr(obj, a)]
    if missing:
        raise TypeError(f"a frontend has name, accepts(model) and lower(model, **options); this one lacks "
                        f"{', '.join(missing)}")


def _is_a(obj_type, module: str, cls: str) -> bool:
    """Whether ``obj_type`` is the class ``module.cls`` or a subclass of it, checked by name: the
    registry cannot import the modules that define what it holds (they import the registry)."""
    return any(c.__module__ == module and c.__qualname__ == cls for c in getattr(obj_type, "__mro__", ()))


def _check_pass(name, obj):
    if not (isinstance(obj, type) and _is_a(obj, "nn2mip.pipeline", "Pass")):
        raise TypeError(f"a pass entry is a subclass of nn2mip.pipeline.Pass, got {obj!r}")
    if obj.name != name:
        raise TypeError(f"the class's name attribute is {obj.name!r}; register it under that name")
    if name == "default":
        raise TypeError("'default' stands for the default pipeline in pass specs; pick another name")


def _check_callable(name, obj):
    if not callable(obj):
        raise TypeError(f"expected a class or factory, got a {type(obj).__name__}")


def _check_task(name, obj):
    if not _is_a(type(obj), "nn2mip.envs.registry", "TaskSpec"):
        raise TypeError(f"a task entry is an nn2mip.envs.TaskSpec, got a {type(obj).__name__}")
    if obj.name != name:
        raise TypeError(f"its TaskSpec is named {obj.name!r}; register it under that name")


frontends = Registry("frontend", "nn2mip.frontends", builtins="nn2mip.frontends", check=_check_frontend)
passes = Registry("pass", "nn2mip.passes", builtins="nn2mip.passes", check=_check_pass)
models = Registry("model class", "nn2mip.models", builtins="nn2mip.models.all", check=_check_callable)
tasks = Registry("task", "nn2mip.tasks", builtins="nn2mip.envs.registry", check=_check_task)
planners = Registry("planner", "nn2mip.planners", builtins="nn2mip.control", check=_check_callable)
