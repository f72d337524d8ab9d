"""Call CasADi-generated C functions through ctypes with preallocated NumPy buffers.

``casadi.external`` costs ~30 us of Python-to-DM conversion per call, more than the
compiled MPC rollout itself; this wrapper copies the inputs into fixed buffers and calls
the C entry point directly (a few microseconds). Inputs and outputs must be dense.
"""

from __future__ import annotations

import ctypes

import numpy as np

_int = ctypes.c_longlong  # casadi_int (CasADi's default: long long)
_dbl_p = ctypes.POINTER(ctypes.c_double)


class CompiledFunction:
    """A generated CasADi function ``name`` in the shared library ``so_path``."""

    def __init__(self, so_path: str, name: str, in_sizes, out_shapes):
        lib = ctypes.CDLL(so_path)
        self._f = lib[name]
        self._f.restype = ctypes.c_int
        work = lib[f"{name}_work"]
        sz = [_int() for _ in range(4)]
        if work(*[ctypes.byref(s) for s in sz]) != 0:
            raise OSError(f"{name}_work failed")
        n_arg, n_res, n_iw, n_w = (max(int(s.value), 1) for s in sz)
        lib[f"{name}_incref"]()
        self._mem = lib[f"{name}_checkout"]()
        self.inputs = [np.zeros(n) for n in in_sizes]
        # CasADi stores matrices column-major: keep (cols, rows) buffers, expose transposes
        self._out = [np.zeros((s[1], s[0]) if len(s) == 2 else s) for s in out_shapes]
        self.outputs = [o.T if o.ndim == 2 else o for o in self._out]
        self._arg = (_dbl_p * n_arg)(*[a.ctypes.data_as(_dbl_p) for a in self.inputs])
        self._res = (_dbl_p * n_res)(*[o.ctypes.data_as(_dbl_p) for o in self._out])
        self._iw = (_int * n_iw)()
        self._w = (ctypes.c_double * n_w)()
        self._args = (self._arg, self._res, self._iw, self._w, ctypes.c_int(self._mem))

    def __call__(self, *inputs):
        """Evaluate; returns views of the output buffers (valid until the next call)."""
        for buf, x in zip(self.inputs, inputs, strict=False):
            buf[:] = np.ravel(x, order="F")  # CasADi's column-major layout
        if self._f(*self._args) != 0:
            raise FloatingPointError("generated function reported an error")
        return self.outputs[0] if len(self.outputs) == 1 else self.outputs
