"""PWA recovery (paper §4): sparsify an MLP [96, 192, 192, 96] to 2 ReLUs on 1,600 samples of
each of two 4-piece piecewise affine functions; compare with L1 channel pruning.

    python examples/pwa_recovery.py [--quick] [-o results/pwa] [--force]

Writes results/pwa/results.json and results/pwa/regions.png and prints the recovered
functions as sympy Piecewise expressions. The same run is ``nn2mip demo pwa``.
"""

import argparse
import sys

from nn2mip.sparsify.pwa_demo import report, run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smaller network and fewer epochs (about a minute)")
    ap.add_argument("-o", "--out", default="results/pwa", help="output folder (default results/pwa)")
    ap.add_argument("--force", action="store_true", help="overwrite existing results")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--save-spectra", action="store_true", help="also save both spectra as checkpoints")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    summary = run(quick=args.quick, out_dir=args.out, seed=args.seed, progress=not args.no_progress,
                  force=args.force, save_spectra=args.save_spectra)
    print(report(summary))
    print(f"\nwrote {args.out}/results.json and {args.out}/regions.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
