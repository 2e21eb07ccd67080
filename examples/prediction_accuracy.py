"""Long-horizon prediction accuracy of the spectrum models (paper Fig. 4a).

The code and the options: :mod:`nn2mip.experiments.prediction` (``--help``).

    python examples/prediction_accuracy.py --quick            # minutes on 2 cores
    python examples/prediction_accuracy.py                    # the paper's sizes (hours)
    python examples/prediction_accuracy.py --tasks push_t --data runs/push.npz
    python examples/prediction_accuracy.py --tasks push_t --spectrum runs/push_exp/spectrum         --data runs/push_exp/push_t.npz --name full        # an existing spectrum, no training
"""

from nn2mip.experiments.prediction import main

if __name__ == "__main__":
    raise SystemExit(main())
