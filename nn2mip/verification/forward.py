"""The reference forward pass a counterexample is re-checked with: onnxruntime for an ONNX
model, torch for a torch model — never the MIP or nn2mip's own IR, so a counterexample is
one the deployed model really gets wrong."""

from __future__ import annotations

import numpy as np

from nn2mip.errors import ModelFileError, ShapeError


class ReferenceForward:
    """``logits(x)`` of one input (flat, float64) through the model's own runtime.

    Args:
        model: an ``onnx.ModelProto``, a path to a ``.onnx`` file, a ``torch.nn.Module`` or a
            ``torch.export.ExportedProgram``.
        sample_shape: the shape one input has for the model (without the batch dimension
            for torch; ONNX models read it from their graph input).
    """

    def __init__(self, model, sample_shape=None):
        from nn2mip.frontends import onnx as onnx_frontend

        self.sample_shape = None if sample_shape is None else tuple(int(s) for s in sample_shape)
        if onnx_frontend.accepts(model):
            self.runtime = "onnxruntime"
            self._run = self._onnx(model)
        else:
            self.runtime = "torch"
            self._run = self._torch(model)

    def _onnx(self, model):
        try:
            import onnxruntime as ort
        except ImportError:
            raise ModelFileError("re-checking counterexamples of an ONNX model needs onnxruntime: "
                                 "pip install 'nn2mip[onnx]'") from None
        from nn2mip.frontends import onnx as onnx_frontend

        proto = onnx_frontend.load(model) if not hasattr(model, "SerializeToString") else model
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1  # one input at a time: threads only cost start-up
        opts.inter_op_num_threads = 1
        sess = ort.InferenceSession(proto.SerializeToString(), opts, providers=["CPUExecutionProvider"])
        inputs = [i for i in sess.get_inputs()]
        if len(inputs) != 1:
            raise ShapeError(f"verification needs a model with one input; this ONNX model has {len(inputs)}")
        inp = inputs[0]
        shape = [d if isinstance(d, int) and d > 0 else 1 for d in inp.shape]
        dtype = np.float64 if "double" in inp.type else (np.float16 if "float16" in inp.type else np.float32)
        out_name = sess.get_outputs()[0].name

        def run(x):
            return np.asarray(sess.run([out_name], {inp.name: x.reshape(shape).astype(dtype)})[0],
                              dtype=np.float64).reshape(-1)

        return run

    def _torch(self, model):
        import torch

        if isinstance(model, torch.export.ExportedProgram):
            module = model.module()
        elif isinstance(model, torch.nn.Module):
            module = model.eval()
        else:
            raise ModelFileError(f"no reference forward pass for a {type(model).__name__}: give an ONNX model, "
                                 "a torch.nn.Module or a torch.export program")
        params = [p for p in module.parameters()] + [b for b in module.buffers()]
        dtype = params[0].dtype if params and params[0].is_floating_point() else torch.float32

        def run(x):
            shape = (1, *self.sample_shape) if self.sample_shape else (1, x.size)
            try:
                with torch.no_grad():
                    y = module(torch.as_tensor(np.asarray(x).reshape(shape), dtype=dtype))
                y = y[0] if isinstance(y, (tuple, list)) else y
                return y.detach().double().cpu().numpy().reshape(-1)
            except Exception as exc:  # a module that is not a one-input classifier
                first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise ShapeError(f"the torch model does not run on one input of shape {shape} "
                                 f"({type(exc).__name__}: {first}); verification needs a classifier with one "
                                 "input whose output is the logits") from None

        return run

    def logits(self, x) -> np.ndarray:
        """The model's outputs at one input ``x`` (any shape with the right number of entries)."""
        return self._run(np.asarray(x, dtype=np.float64))


def margin(logits, label: int, target: int | None = None) -> float:
    """``logits[label] - max_{k != label} logits[k]``, or ``- logits[target]`` with a target."""
    logits = np.asarray(logits, dtype=np.float64).reshape(-1)
    if target is not None:
        return float(logits[label] - logits[target])
    others = np.delete(logits, label)
    return float(logits[label] - others.max())
