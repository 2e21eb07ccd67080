"""Task names -> constructors and data-collection defaults.

``make(name, **kw)`` builds a task; ``spec(name)`` gives its :class:`TaskSpec` (the
paper's dataset size, episode length, and the small ``--quick`` size). Constructors are
imported lazily so that ``import nn2mip.envs`` stays cheap (no mujoco unless asked).
The names live in :data:`nn2mip.registry.tasks` (``TASKS`` here); other packages add tasks
through the entry-point group ``nn2mip.tasks`` (an entry is a :class:`TaskSpec`).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

from nn2mip.errors import Nn2mipError, RegistryError
from nn2mip.registry import tasks as TASKS


class TaskParameterError(Nn2mipError, TypeError):
    """A task constructor argument that the task does not have."""


@dataclass(frozen=True)
class TaskSpec:
    """How to build a task and how much random data to collect from it by default."""

    name: str
    factory: str  # "module:Class"
    transitions: int  # the paper's dataset size
    episode_length: int  # actions per episode of random interaction
    quick_transitions: int  # `nn2mip collect --quick`
    defaults: dict = field(default_factory=dict)  # constructor keyword defaults for collection
    doc: str = ""

    def constructor(self):
        module, cls = self.factory.split(":")
        return getattr(importlib.import_module(module), cls)


def register_task(spec: TaskSpec, aliases=(), origin: str | None = None) -> TaskSpec:
    """Add a task under ``spec.name`` (and ``aliases``); a taken name is a RegistryError."""
    return TASKS.register(spec.name, spec, origin=origin or spec.factory, aliases=aliases)


for _spec in (
    TaskSpec("push_t", "nn2mip.envs.push_t:PushTEnv", 50_000, 10, 2_000,
             doc="push a T-shaped object to a target pose (8 keypoint coordinates)"),
    TaskSpec("sorting", "nn2mip.envs.sorting:SortingEnv", 150_000, 10, 2_000, {"n_colors": 2, "n_per_color": 1},
             doc="push coloured discs into their colour's goal region"),
    TaskSpec("rope", "nn2mip.envs.rope:RopeEnv", 60_000, 10, 1_000,
             doc="push a rope (pymunk chain) into a goal shape (4 or 8 keypoints)"),
    TaskSpec("cartpole", "nn2mip.envs.gym_tasks:CartPoleTask", 50_000, 20, 2_000,
             doc="gymnasium CartPole-v1, discrete action {0, 1}"),
    TaskSpec("reacher", "nn2mip.envs.gym_tasks:ReacherTask", 50_000, 50, 2_000,
             doc="gymnasium Reacher-v5 (version=4 for v4), torques in [-1, 1]^2"),
):
    # "pushing" is what the paper and docs/design.md call the Push-T task
    register_task(_spec, aliases=("pushing", "push", "pusht") if _spec.name == "push_t" else ())

# push-T among static obstacles: the physics of free pushes is push-T's, so push-T data and models
# are reused (collect push_t for its models; random pushes here would also hit the obstacles)
register_task(TaskSpec("push_t_obstacles", "nn2mip.envs.push_t_obstacles:PushTObstaclesEnv", 50_000, 10, 2_000,
                       doc="push the T to its goal without touching static convex obstacles"))


def spec(name: str) -> TaskSpec:
    """The :class:`TaskSpec` of a task name (aliases: pushing/push -> push_t)."""
    try:
        return TASKS.get(name)
    except RegistryError as exc:
        if name == "pwa":
            raise RegistryError(f"{exc} ('pwa' is a dataset of functions, made by nn2mip.envs.pwa, not an "
                                "environment)") from None
        raise


def make(name: str, **kw):
    """Build task ``name`` (``push_t``, ``sorting``, ``rope``, ``cartpole``, ``reacher``) with keyword
    arguments for its constructor (e.g. ``make("sorting", n_colors=3, n_per_color=2)``)."""
    s = spec(name)
    cls = s.constructor()
    kw = {**s.defaults, **kw}
    unknown = sorted(set(kw) - set(_parameters(cls)))
    if unknown and not _takes_any(cls):
        raise TaskParameterError(f"task {s.name!r} has no parameter(s) {', '.join(unknown)}; its parameters: "
                        f"{', '.join(sorted(_parameters(cls)))}")
    return cls(**kw)


def _parameters(cls) -> set[str]:
    """Keyword parameters of a task class, its PushEnv base included."""
    import inspect

    names: set[str] = set()
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters.values()
        names |= {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self"}
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            break
    return names


def _takes_any(cls) -> bool:
    """Whether unknown keywords are legitimately forwarded (to ``gymnasium.make``)."""
    from nn2mip.envs.gym_tasks import GymTask

    return issubclass(cls, GymTask)


def task_names() -> list[str]:
    """The registered task names (no aliases), sorted."""
    return sorted(TASKS)
