"""``nn2mip demo``: the main job end to end, in minutes on a 2-core CPU.

The default task is object sorting (pymunk discs of two colours pushed into their colours'
goal discs), the task where this project's own closed-loop runs put the MIP planner ahead
of MPPI at equal time per step (README, "sorting": the 8-ReLU GNN, horizon 1). The demo:

1. collects random pushes with 2 objects;
2. trains a graph network (:class:`~nn2mip.models.gnn.InteractionGNN`, every unit a ReLU)
   on them, with resting far objects added so it generalises to more objects;
3. sparsifies it in rounds (each unit: ReLU, identity or zero) down to a few ReLUs;
4. compiles the sparse model for 4 objects into a MIP (sizes naive vs after the passes);
5. runs closed-loop MPC episodes, MIP (CBC) vs MPPI at the same seconds per step, from the
   same starts and goals, and reports which one ended closer to the goals.

``--quick`` (what CI runs) is a smaller version of the same pipeline on 2 objects. ``nn2mip
demo push`` runs the pushing pipeline instead (where the MIP and MPPI are about even) and
``nn2mip demo pwa`` the sparsifier's piecewise-affine recovery.

Every number the report prints is in ``summary.json``; the run refuses to write into a folder
that holds anything without ``force``.
"""

from nn2mip.experiments.demo.common import prepare_out, small_model_threads
from nn2mip.experiments.demo.push import DemoConfig, format_demo, run_push_demo
from nn2mip.experiments.demo.sorting import (
    SORTING_FILES,
    SortingDemoConfig,
    format_sorting_report,
    run_sorting_demo,
)

__all__ = ["DemoConfig", "SORTING_FILES", "SortingDemoConfig", "format_demo", "format_sorting_report", "prepare_out",
           "run_push_demo", "run_sorting_demo", "small_model_threads"]
