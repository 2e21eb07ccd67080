"""Verification on scikit-learn's bundled 8x8 digits: train a small classifier (seconds), export
it to ONNX with torch's exporter, and certify test images over l-inf balls (pixels in [0, 1],
the ball clipped to that range) at eps 0.01, 0.02, 0.05 with nn2mip's MIPs; counterexamples are
re-checked by onnxruntime.

    python examples/verify_digits.py                       # 50 images, 60 s per image, CBC
    python examples/verify_digits.py --quick               # 5 images, 5 s per image
    python examples/verify_digits.py --arch cnn            # conv-relu-maxpool-dense

Writes the model to --work (default runs/verify_digits/) and the summary (counts, per-image
bounds and statuses) to -o. The same query on any model: nn2mip verify MODEL --input X.npy.
"""

import argparse
import json

from nn2mip.errors import run_script
from nn2mip.experiments.verify_digits import ARCHS, EPSILONS, run
from nn2mip.fileio import atomic_path, check_writable, to_jsonable


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arch", default="mlp", choices=ARCHS, help="mlp (64-32-32-10) or cnn (default mlp)")
    ap.add_argument("--images", type=int, default=50, help="test images (default 50)")
    ap.add_argument("--epsilons", default=",".join(map(str, EPSILONS)), help="comma list (default 0.01,0.02,0.05)")
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds per image (default 60)")
    ap.add_argument("--solver", default="cbc", choices=["cbc", "highs"], help="MIP solver (default cbc)")
    ap.add_argument("--quick", action="store_true", help="5 images, 5 s per image")
    ap.add_argument("--work", default="runs/verify_digits", help="model and images (default runs/verify_digits)")
    ap.add_argument("-o", "--output", default=None, help="summary JSON (default results/verify_digits/digits_ARCH.json)")
    ap.add_argument("--force", action="store_true", help="overwrite the summary and the files in --work")
    args = ap.parse_args(argv)
    if args.quick:
        args.images, args.time_limit = 5, 5.0
    out = check_writable(args.output or f"results/verify_digits/digits_{args.arch}.json", args.force)
    summary = run(args.work, arch=args.arch, n_images=args.images,
                  epsilons=[float(e) for e in args.epsilons.split(",")], time_limit=args.time_limit,
                  solver=args.solver, force=args.force)
    for r in summary["runs"]:  # the per-class solves stay out of the summary file (size)
        for entry in r["inputs"]:
            entry.pop("classes", None)
    with atomic_path(out, force=args.force) as tmp:
        tmp.write_text(json.dumps(to_jsonable(summary), indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    run_script(main, __file__)
