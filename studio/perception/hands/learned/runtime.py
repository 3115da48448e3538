"""Running a TFLite model: ai-edge-litert's interpreter (XNNPACK on the CPU), one per model and thread.

Why ai-edge-litert and not OpenCV's ``cv2.dnn.readNetFromTFLite`` (no extra dependency): on this machine
it is ~4x faster on both hand models with the same outputs (within 1e-4); figures in docs/hands.md.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["TfliteModel"]


class TfliteModel:
    """One TFLite model with a float32 NHWC input; ``model(x)`` returns its outputs in the model's order.

    Not thread-safe (the interpreter holds the tensors): make one per thread. ``num_threads`` defaults to 1
    (the studio's other stages and its worker process use the second core)."""

    def __init__(self, path: str | os.PathLike, num_threads: int = 1):
        from ai_edge_litert.interpreter import Interpreter   # noqa: PLC0415 - ~0.2 s import, only when used

        self.path = Path(path)
        self._it = Interpreter(model_path=str(self.path), num_threads=num_threads)
        self._it.allocate_tensors()
        inp = self._it.get_input_details()[0]
        self.input_shape = tuple(int(s) for s in inp["shape"])     # (1, H, W, 3)
        self._in = inp["index"]
        # outputs sorted by name (Identity, Identity_1, ...): the order the model was exported with
        outs = sorted(self._it.get_output_details(), key=lambda o: (len(o["name"]), o["name"]))
        self._outs = [o["index"] for o in outs]

    def __call__(self, x: np.ndarray) -> list[np.ndarray]:
        """Outputs (copies) for the input ``x`` of :attr:`input_shape`, float32 in [0, 1]."""
        self._it.set_tensor(self._in, np.ascontiguousarray(x, dtype=np.float32).reshape(self.input_shape))
        self._it.invoke()
        return [self._it.get_tensor(i) for i in self._outs]
