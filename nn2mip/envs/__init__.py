"""Tasks of the paper as gymnasium environments (pymunk pushing, sorting, rope; CartPole, Reacher).

``nn2mip.envs.make(name, **kw)`` builds one; every task is a :class:`TaskEnv` with flat
float observations/actions, ``sample_action``, ``sample_goal`` and ``metrics``. Random
datasets come from :func:`nn2mip.envs.collect.collect` (``nn2mip collect`` on the command line).
"""

from nn2mip.envs.base import PushEnv, TaskEnv
from nn2mip.envs.registry import TASKS, TaskSpec, make, register_task, spec, task_names

__all__ = ["TaskEnv", "PushEnv", "make", "spec", "task_names", "register_task", "TaskSpec", "TASKS"]
