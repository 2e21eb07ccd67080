"""The settings of a pushing run (:class:`Config`: data, model, planners, protocol).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class Config:
    transitions: int = 50_000
    hidden: tuple = (128, 128, 128)
    rollout: int = 5
    schedule: tuple = (36, 24, 18, 15)
    epochs_initial: int = 30
    epochs_per_round: int = 10
    batch_size: int = 128
    epochs_polish: int = 0  # per round, the saved sparse model trained on with its kinds frozen
    # collect only ``transitions`` minus this dataset's pushes (seed + 1) and train on both
    extend_data: str | None = None
    # the collected pushes drawn uniformly from the push region fitted to extend_data (the
    # pushes planners can choose), not aimed through the T; the comparison then uses that region
    region_data: bool = False
    # small ReLU/ID penalties: with the demo's lam_relu 2e-3 the search turned all but 0-2 of
    # the budget's units into identities (a near-linear model, val loss 1.47 vs 0.70 full)
    lam_relu: float = 1e-5
    lam_id: float = 1e-5
    # DAgger-style: a finished run (its data and spectrum) whose planners' closed loops on fresh
    # goals, plus noisy branches from every state they visit, are added to its data (stage 1)
    aggregate_from: str | None = None
    aggregate_episodes: int = 80
    aggregate_branches: int = 4
    aggregate_noise: float = 10.0
    # "object": the model reads keypoints and push relative to the T's centre
    # (PushTEnv.object_frame_map, translation invariant); "world": raw coordinates
    frame: str = "world"
    models: tuple = (35, 24, 18, 15)  # relu counts compared in closed loop (Fig. 5) and open loop (Fig. 4b)
    full_models: tuple = (24,)  # models every planner runs on; the others run sweep_planners only
    planners: tuple = ("mip", "mppi", "cem", "gd")
    sweep_planners: tuple = ("mip", "mppi")
    episodes: int = 20
    steps: int = 10
    horizon: int = 2
    time_limit: float = 1.0
    region_quantile: float = 0.95
    # pushes must end within this of the T's centre (the data's 95% quantile is ~80): with 80,
    # ~60% of closed-loop pushes after the first missed the T (the model, smooth across the
    # contact boundary, predicts motion for them); with 25 every planner's push goes through
    # the T's middle and final errors halved for MIP and MPPI alike on 6 goals (None: fitted)
    region_end_radius: float | None = 25.0
    # replaces the fitted bound on the push vector |end - start| per coordinate (None: fitted)
    region_max_push: float | None = None
    # every planner's push region shrinks after a push that gained far less than the model
    # predicted and grows back after good ones (nn2mip.control.region.AdaptiveRegion)
    adaptive_region: bool = False
    # other spectra (directories) whose model of each ReLU count is averaged with RUN's:
    # planners plan on the MeanEnsemble (nn2mip.models.ensemble), the MIP with every member's binaries
    ensemble: tuple = ()
    # the MIP planner in a worker process (nn2mip.control.isolated): a CBC crash (SIGABRT in a
    # heuristic, seen here) costs one step, logged with the shifted plan, not the run. It solves
    # the same MIPs, so it is not part of the episode logs' fingerprint
    solver_process: bool = True
    openloop_goals: int = 20
    # open loop only: the MIP also with this longer limit on full_models, to show how far the
    # per-step incumbent is from what CBC proves given time (None: skip)
    openloop_long_limit: float | None = 10.0
    # tuned settings, the same effort for each (see the module doc); the MIP spends warm_time
    # of its step on a warm-start sampler and the rest in CBC
    planner_options: dict = field(default_factory=lambda: {
        "mppi": {"noise": 0.05, "temperature": 0.01, "samples": 1000},
        "cem": {},
        "gd": {"restarts": 32},
        "mip": {"warm_planner": "mppi", "warm_time": 0.2}})
    seed: int = 0
    # seed of stage 2 alone (weights, data split, gates); None: ``seed``. Another value trains an
    # independent model on the same data, e.g. an ensemble member, while the goals stay the same
    train_seed: int | None = None
    workers: int = 2
    extra: dict = field(default_factory=dict)

    @classmethod
    def quick(cls) -> "Config":
        return cls(openloop_long_limit=2.0, transitions=2000, hidden=(48, 48), rollout=3, schedule=(24, 12), epochs_initial=8,
                   epochs_per_round=3, models=(12,), full_models=(12,), planners=("mip", "mppi"), episodes=2,
                   steps=3, horizon=2, time_limit=0.5, openloop_goals=2)
