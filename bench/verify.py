"""Verification of the digits classifier: nn2mip against OMLT's ONNX route, the same solver.

One ONNX model (nn2mip.experiments.verify_digits: 64-32-32-10 ReLU on scikit-learn's 8x8
digits, torch's exporter), the first test images, l-inf balls clipped to [0, 1]. Routes, each
building its MIP from the ONNX file for every image (image by image, the routes interleaved) and
asked the same per-class questions by the same loop (:func:`nn2mip.verification.certify`: runner-up class first, stop at the first
counterexample, the time limit per image over all its classes):

* ``nn2mip-highs``: ``nn2mip.compile(path, input_bounds=ball)`` with its default passes (interval
  and symbolic bounds, stable ReLUs removed), solved by HiGHS (highsbox, through python-mip);
* ``omlt-highs``: OMLT 1.2's ``load_onnx_neural_network`` with the ball as input bounds, its
  ``ReluBigMFormulation`` (big-M with OMLT's interval bounds) in a pyomo model, solved by HiGHS
  through pyomo's appsi interface (highspy): the same solver;
* ``nn2mip-cbc``: nn2mip on its default solver, CBC (pyomo has no CBC without a cbc binary,
  python-mip embeds libCbc, so OMLT cannot be run on CBC here).

Reported per route and epsilon: build seconds (per image, from the ONNX file to a solvable
model), solve seconds, verified / counterexample / unknown counts; every counterexample is
re-checked by onnxruntime inside ``certify`` (a point that does not reproduce is not counted).
With ``--decide`` every route's MIPs carry the same extra row ``margin <= tol`` (OMLT's as a pyomo
constraint), so an infeasible MIP proves its class without closing the gap to the exact minimum.
The ratios: OMLT's build time over nn2mip's (same images), and verified counts side by side.

    python bench/verify.py --images 50 --time-limit 60          # results/verify_digits/verify.json (~12 min)
    python bench/verify.py --quick                              # 3 images, 2 s: a smoke run
    python bench/verify.py --decide -o results/verify_digits/verify_decide.json   # statuses only

Needs the ``bench`` extra (``pip install 'nn2mip[bench]'``: omlt, pyomo) and ``verify``
(scikit-learn). ``--arch cnn`` runs the conv-relu-maxpool-dense model instead (OMLT reads it
after :func:`omlt_pooling` rewrites two spellings its reader lacks).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import platform
import sys
import time

import numpy as np

ROUTES = ("nn2mip-highs", "omlt-highs", "nn2mip-cbc")



def omlt_pooling(proto):
    """The model as OMLT 1.2's ONNX reader takes it, the function unchanged: it reads a pooling
    ``kernel_shape`` as ``[depth, *spatial]`` (standard ONNX, and torch's exporter, write only
    the spatial sizes), so a depth of 1 goes in front; and it has no ``Flatten`` (torch's
    exporter writes one before the dense layers), so that becomes a ``Reshape`` to ``[-1]``
    (OMLT's layers carry no batch axis)."""
    import onnx

    flats = [n for n in proto.graph.node if n.op_type == "Flatten"]
    if flats:
        const = onnx.helper.make_node("Constant", [], ["omlt_flat"], name="omlt_flat",  # OMLT reads shapes from Constant nodes
                                      value=onnx.numpy_helper.from_array(np.array([-1], dtype=np.int64)))
        proto.graph.node.insert(0, const)
        for node in flats:
            node.op_type = "Reshape"
            del node.attribute[:]
            node.input.append("omlt_flat")
    for node in proto.graph.node:
        if node.op_type in ("MaxPool", "AveragePool"):
            for a in node.attribute:
                if a.name == "kernel_shape" and len(a.ints) == 2:
                    new = onnx.helper.make_attribute("kernel_shape", [1, *a.ints])
                    a.CopyFrom(new)
    return proto

class OmltMargins:
    """OMLT's ONNX route for one ball: the network block built with big-M, one objective per class."""

    def __init__(self, path, lo, hi):
        import onnx
        import pyomo.environ as pyo
        from omlt import OmltBlock
        from omlt.io.onnx import load_onnx_neural_network
        from omlt.neuralnet import ReluBigMFormulation
        from pyomo.contrib.appsi.solvers import Highs

        t0 = time.perf_counter()
        proto = omlt_pooling(onnx.load(str(path)))
        # OMLT indexes the input by its static dimensions (a dynamic batch axis is dropped)
        dims = [d.dim_value for d in proto.graph.input[0].type.tensor_type.shape.dim if d.dim_value > 0]
        keys = [k[0] if len(k) == 1 else k for k in np.ndindex(*dims)]  # pyomo: 1-d indices are ints
        net = load_onnx_neural_network(proto, input_bounds={k: (float(lo[i]), float(hi[i]))
                                                            for i, k in enumerate(keys)})
        m = pyo.ConcreteModel()
        m.nn = OmltBlock()
        m.nn.build_formulation(ReluBigMFormulation(net))
        m.margin = pyo.Objective(expr=0.0)
        # the build ends with the model in the solver, as nn2mip's does (its rows go straight into
        # HiGHS): appsi's persistent interface translates it once, later solves send only changes
        self.opt = Highs()
        self.opt.config.load_solution = False
        self.opt.config.stream_solver = False
        from nn2mip.solvers.highs import highspy_threads_option

        self.opt.highs_options = highspy_threads_option(1)  # {} where the scheduler runs another count
        self.opt.set_instance(m)
        self.model, self.in_keys, self.out_keys = m, keys, sorted(m.nn.outputs.keys())
        self.build_seconds = time.perf_counter() - t0

    def solve(self, label, other, time_limit, start=None, cutoff=None):
        import pyomo.environ as pyo
        from pyomo.contrib.appsi.base import TerminationCondition as TC

        from nn2mip.verification import MarginSolve

        m, opt = self.model, self.opt
        m.del_component(m.margin)
        out = m.nn.outputs
        m.margin = pyo.Objective(expr=out[self.out_keys[label]] - out[self.out_keys[other]], sense=pyo.minimize)
        opt.config.time_limit = None if time_limit is None else float(time_limit)
        if hasattr(m, "cutoff"):
            m.del_component(m.cutoff)
        if cutoff is not None:  # the same row nn2mip's decide mode adds
            m.cutoff = pyo.Constraint(expr=out[self.out_keys[label]] - out[self.out_keys[other]] <= float(cutoff))
        t0 = time.perf_counter()
        res = opt.solve(m)
        seconds = time.perf_counter() - t0
        status = {TC.optimal: "optimal", TC.maxTimeLimit: "feasible", TC.infeasible: "infeasible"}.get(
            res.termination_condition, str(res.termination_condition))
        value = res.best_feasible_objective
        value = math.nan if value is None else float(value)
        bound = res.best_objective_bound
        bound = math.nan if bound is None or not math.isfinite(bound) or status not in ("optimal", "feasible") \
            else float(bound)
        x = None
        if math.isfinite(value):
            res.solution_loader.load_vars()
            x = np.array([pyo.value(m.nn.inputs[k]) for k in self.in_keys])
        if status == "feasible" and not math.isfinite(value):
            status = "no_solution"
        if status == "infeasible" and cutoff is not None:
            return MarginSolve(other, "infeasible", math.nan, float(cutoff), "infeasible", seconds)
        return MarginSolve(other, status, value, bound, "solver" if math.isfinite(bound) else "", seconds, x)


def margins_factory(route: str, path):
    from nn2mip.verification import Nn2mipMargins

    if route == "omlt-highs":
        return lambda lo, hi: OmltMargins(path, lo, hi)
    solver = route.split("-")[1]
    return lambda lo, hi: Nn2mipMargins(str(path), lo, hi, solver=solver)


def run_epsilon(routes, path, X, y, eps, time_limit, forward, decide=False) -> list:
    """Every route on every image at one epsilon, image by image with the routes interleaved (their
    order rotating), so the load of a shared machine falls on all routes alike."""
    from nn2mip.verification import ball, certify

    makers = {route: margins_factory(route, path) for route in routes}
    certs = {route: [] for route in routes}
    for i, (x, label) in enumerate(zip(X, y)):
        lo, hi = ball(x, eps, (0.0, 1.0))
        for j in range(len(routes)):
            route = routes[(i + j) % len(routes)]
            margins = makers[route](lo, hi)
            certs[route].append(certify(margins, forward, x, lo, hi, index=i, epsilon=eps, label=int(label),
                                        time_limit=time_limit, warm_start=False, decide=decide))
    out = []
    for route in routes:
        cs = certs[route]
        counts = {s: sum(c.status == s for c in cs) for s in ("verified", "counterexample", "unknown")}
        out.append({"route": route, "epsilon": eps, "counts": counts,
                    "build_seconds": [c.build_seconds for c in cs], "solve_seconds": [c.solve_seconds for c in cs],
                    "statuses": [c.status for c in cs], "margin_lower": [c.margin_lower for c in cs],
                    "margin_upper": [c.margin_upper for c in cs],
                    "counterexample_margins_onnxruntime": [c.counterexample_margin for c in cs
                                                           if c.status == "counterexample"],
                    "notes": [c.note for c in cs if c.note]})
    return out


def plot(summary, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eps = summary["epsilons"]
    routes = [r for r in summary["routes"]]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    width = 0.8 / len(routes)
    for j, route in enumerate(routes):
        runs = [r for r in summary["runs"] if r["route"] == route]
        xs = np.arange(len(eps)) + j * width
        bottom = np.zeros(len(eps))
        for status, color in (("verified", "tab:green"), ("counterexample", "tab:red"), ("unknown", "tab:gray")):
            vals = np.array([r["counts"][status] for r in runs])
            a.bar(xs, vals, width, bottom=bottom, color=color, edgecolor="k", linewidth=0.4,
                  label=status if j == 0 else None)
            bottom += vals
        for x0, r in zip(xs, runs):
            a.text(x0, bottom.max() + 0.3, route.replace("-", "\n"), ha="center", fontsize=6)
        b.plot(eps, [np.median(r["build_seconds"]) for r in runs], "o-", label=route)
    a.set_xticks(np.arange(len(eps)) + 0.4 - width / 2, [f"eps {e:g}" for e in eps])
    a.set_ylabel(f"images (of {summary['n_images']}), {summary['time_limit']:g} s limit")
    a.legend(fontsize=7, loc="lower left")
    b.set_yscale("log")
    b.set_xlabel("epsilon")
    b.set_ylabel("build seconds per image (median)")
    b.legend(fontsize=7)
    fig.suptitle("digits MLP 64-32-32-10: verification from one ONNX file"
                 + (" (decide: margin <= tol rows)" if summary.get("decide") else " (exact minimum margins)"), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--images", type=int, default=50)
    ap.add_argument("--epsilons", default="0.01,0.02,0.05")
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--routes", default=",".join(ROUTES))
    ap.add_argument("--arch", default="mlp", choices=["mlp", "cnn"])
    ap.add_argument("--decide", action="store_true",
                    help="every route's MIPs get the row margin <= tol: infeasible proves a class (certify(decide=True))")
    ap.add_argument("--quick", action="store_true", help="3 images, eps 0.02, 2 s: a smoke run")
    ap.add_argument("--work", default="runs/verify_digits", help="where the model and images are written")
    ap.add_argument("-o", "--output", default="results/verify_digits/verify.json")
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    logging.getLogger("pyomo").setLevel(logging.ERROR)  # OMLT sets scaled inputs to 0 outside bounds: noise
    from nn2mip.experiments.verify_digits import build, input_shape
    from nn2mip.fileio import atomic_path, check_writable, to_jsonable
    from nn2mip.verification import ReferenceForward

    if args.quick:
        args.images, args.epsilons, args.time_limit = 3, "0.02", 2.0
    out = check_writable(args.output, args.force)
    epsilons = [float(e) for e in args.epsilons.split(",")]
    routes = args.routes.split(",")
    made = build(args.work, args.arch, force=True)
    X = made["X_test"][:args.images].reshape(args.images, -1).astype(np.float64)
    y = made["y_test"][:args.images]
    import onnx

    forward = ReferenceForward(onnx.load(made["model"]), sample_shape=input_shape(args.arch))
    print(f"model {made['model']}: test accuracy {made['test_accuracy']:.3f}, {args.images} images", file=sys.stderr)
    runs = []
    for eps in epsilons:
        for r in run_epsilon(routes, made["model"], X, y, eps, args.time_limit, forward, decide=args.decide):
            runs.append(r)
            print(f"eps {eps:g} {r['route']:13s} {r['counts']}  build median {np.median(r['build_seconds']):.3f} s  "
                  f"solve total {sum(r['solve_seconds']):.1f} s", file=sys.stderr)
    ratios = {}
    for eps in epsilons:
        by = {r["route"]: r for r in runs if r["epsilon"] == eps}
        if "omlt-highs" in by and "nn2mip-highs" in by:
            o, n = by["omlt-highs"], by["nn2mip-highs"]
            ratios[f"{eps:g}"] = {
                "build_omlt_over_nn2mip": float(np.sum(o["build_seconds"]) / max(np.sum(n["build_seconds"]), 1e-9)),
                "verified_nn2mip_highs": n["counts"]["verified"], "verified_omlt_highs": o["counts"]["verified"],
                "verified_nn2mip_cbc": by.get("nn2mip-cbc", {}).get("counts", {}).get("verified")}
    import mip

    summary = {"benchmark": "verify_digits", "arch": args.arch, "model": made["model"],
               "test_accuracy": made["test_accuracy"], "n_images": args.images, "epsilons": epsilons,
               "time_limit": args.time_limit, "decide": args.decide, "routes": routes, "clip": [0.0, 1.0], "runs": runs, "ratios": ratios,
               "versions": {"python": platform.python_version(), "mip": mip.__version__,
                            "omlt": _version("omlt"), "pyomo": _version("pyomo"), "highspy": _version("highspy")},
               "command": "python bench/verify.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    with atomic_path(out, force=args.force) as tmp:
        tmp.write_text(json.dumps(to_jsonable(summary), indent=1) + "\n")
    with atomic_path(out.with_suffix(".png"), force=args.force) as tmp:
        plot(summary, tmp)
    print(json.dumps(to_jsonable({"ratios": ratios, "counts": {f"{r['route']}@{r['epsilon']:g}": r["counts"]
                                                                for r in runs}}), indent=1))
    return 0


def _version(name):
    try:
        from importlib.metadata import version

        return version(name)
    except Exception:
        return None


if __name__ == "__main__":
    sys.exit(main())
