"""Verification: the minimum margin of a classifier over an l-inf ball, as MIPs nn2mip compiles.

``nn2mip.verification.verify(model, x, epsilon)`` returns a :class:`VerificationResult` with one
:class:`Certificate` per input: ``verified`` (a proven lower bound of the margin above 0),
``counterexample`` (an input in the ball the model's own runtime misclassifies) or ``unknown``.

* :mod:`.core`: the query, the per-class MIPs and the certificate logic;
* :mod:`.forward`: the reference forward pass counterexamples are re-checked with
  (onnxruntime for ONNX, torch for torch models).
"""

from nn2mip.verification.core import (
    COUNTEREXAMPLE,
    UNKNOWN,
    VERIFIED,
    Certificate,
    MarginSolve,
    Nn2mipMargins,
    VerificationError,
    VerificationResult,
    ball,
    certify,
    split_inputs,
    verify,
)
from nn2mip.verification.forward import ReferenceForward, margin

__all__ = ["verify", "certify", "ball", "split_inputs", "Nn2mipMargins", "MarginSolve", "Certificate",
           "VerificationResult", "VerificationError", "ReferenceForward", "margin", "VERIFIED", "COUNTEREXAMPLE",
           "UNKNOWN"]
