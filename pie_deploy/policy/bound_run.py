"""One onnxruntime session run per control period through an IOBinding instead of ``InferenceSession.run``.

``run(names, feeds)`` converts every feed to an OrtValue, allocates every output and checks its arguments in
Python each call: for the small graphs of a control step (a 45-input MLP runs in a few microseconds) that is most
of the call. `BoundRun` binds each input once per array object (a C-contiguous array of the input's dtype is
read in place, so the same object refilled needs no new binding) and each output to a buffer of its own, and
hands back fresh copies of the outputs, as ``run`` does. The kernels and their inputs are the same, so the
outputs are the same floats (a test compares the two bit for bit).

Blocking: each call runs the graph on the calling thread (the session's own intra-op threads aside). Not for
several threads at once: the binding is one caller's (a runner serves one control loop).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import onnxruntime as ort


class BoundRun:
    """``session.run(output_names, feeds)`` through an IOBinding, for a session fed arrays of fixed shapes.

    The first call runs the plain way and learns each output's shape and dtype from its result; later calls
    write the outputs into buffers bound to those shapes. Feeds must keep their shapes and dtypes from call to
    call (a control step's inputs do); `PolicyRunner` checks the shapes of what it feeds.
    """

    def __init__(self, session: ort.InferenceSession, output_names: list[str]) -> None:
        self.session = session
        self.output_names = list(output_names)
        self._binding = session.io_binding()
        # onnxruntime's C-level objects, where this build has them: its Python wrappers add checks per call
        # (graph-capture and pinning bookkeeping) that a CPU session fed the same arrays never needs.
        self._c_session = getattr(session, "_sess", None)
        self._c_binding = getattr(self._binding, "_iobinding", None)
        self._options = ort.RunOptions()
        self._input_dtypes = {i.name: _numpy_dtype(i.type) for i in session.get_inputs()}
        self._bound: dict[str, np.ndarray] = {}  # array objects read in place (references keep them alive)
        self._outputs: list[np.ndarray] | None = None

    def __call__(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        """The outputs (fresh arrays, ``output_names`` order) for ``feeds`` (name -> array)."""
        if self._outputs is None or self._c_session is None or self._c_binding is None:
            return self._first_run(feeds)
        binding, bound = self._c_binding, self._bound
        for name, value in feeds.items():
            if bound.get(name) is not value:
                binding.bind_input(name, value)
                # An array of another dtype or layout is copied when bound, so refilling it would not reach
                # the graph: only one read in place may skip the next binding.
                if value.flags.c_contiguous and value.dtype == self._input_dtypes.get(name):
                    bound[name] = value
                else:
                    bound.pop(name, None)
        self._c_session.run_with_iobinding(binding, self._options)
        return [buffer.copy() for buffer in self._outputs]

    def _first_run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        outputs = self.session.run(self.output_names, feeds)
        if self._c_session is not None and self._c_binding is not None:  # learn the shapes, bind once
            buffers = [np.empty_like(np.asarray(o)) for o in outputs]
            for name, buffer in zip(self.output_names, buffers):
                self._binding.bind_output(name, "cpu", 0, buffer.dtype, list(buffer.shape), buffer.ctypes.data)
            self._outputs = buffers
        return outputs


def _numpy_dtype(onnx_type: str) -> Any:
    """numpy's dtype for an onnxruntime type string (``tensor(float)``), None for one it has not."""
    names = {"tensor(float)": np.float32, "tensor(double)": np.float64, "tensor(int64)": np.int64,
             "tensor(int32)": np.int32, "tensor(bool)": np.bool_, "tensor(float16)": np.float16}  # fmt: skip
    found = names.get(onnx_type)
    return None if found is None else np.dtype(found)
