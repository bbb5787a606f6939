"""Array back-ends for the one definition of the surrogate's step (``forgerl.surrogate.model``).

The model math is written once against this small interface and evaluated three ways: with torch (training
and the batched Process), with NumPy (a single env, where torch's per-call overhead would dominate) and with
CasADi (the MPC, which needs native symbolic operations for IPOPT's exact derivatives).

Layout: a per-sample vector is a 2-D array of shape (n, B) — quantities in rows, samples in columns — so
``W @ x`` is a dense layer in all three back-ends (CasADi's column vectors are the B = 1 case). Every smooth
function is spelled out the same way in each back-end (softplus as ``max(x, 0) + log(1 + exp(-|x|))``), so the
three agree to round-off.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

Array = Any


class TorchOps:
    """torch tensors (float64 in training and export checks)."""

    @staticmethod
    def mm(w: Array, x: Array) -> Array:
        return w @ x

    exp = staticmethod(torch.exp)
    log = staticmethod(torch.log)
    tanh = staticmethod(torch.tanh)
    abs = staticmethod(torch.abs)

    @staticmethod
    def maximum(a: Array, b: float) -> Array:
        return torch.clamp(a, min=b)

    @staticmethod
    def vcat(parts: list[Array]) -> Array:
        return torch.cat(parts, dim=0)

    @staticmethod
    def sum_rows(x: Array) -> Array:
        return x.sum(dim=0, keepdim=True)

    @staticmethod
    def max_rows(x: Array) -> Array:
        return x.max(dim=0, keepdim=True).values

    @staticmethod
    def const(value: np.ndarray, like: Array) -> Array:
        return torch.as_tensor(value, dtype=like.dtype)


class NumpyOps:
    """NumPy arrays: the fast path for one env."""

    @staticmethod
    def mm(w: Array, x: Array) -> Array:
        return w @ x

    exp = staticmethod(np.exp)
    log = staticmethod(np.log)
    tanh = staticmethod(np.tanh)
    abs = staticmethod(np.abs)

    @staticmethod
    def maximum(a: Array, b: float) -> Array:
        return np.maximum(a, b)

    @staticmethod
    def vcat(parts: list[Array]) -> Array:
        return np.concatenate(parts, axis=0)

    @staticmethod
    def sum_rows(x: Array) -> Array:
        return x.sum(axis=0, keepdims=True)

    @staticmethod
    def max_rows(x: Array) -> Array:
        return x.max(axis=0, keepdims=True)

    @staticmethod
    def const(value: np.ndarray, like: Array) -> Array:
        return np.asarray(value, dtype=np.float64)


class CasadiOps:
    """CasADi SX/MX column vectors (B = 1): native operations, so IPOPT gets exact derivatives."""

    def __init__(self) -> None:
        import casadi

        self.ca = casadi

    def mm(self, w: Array, x: Array) -> Array:
        return self.ca.mtimes(self.ca.DM(np.asarray(w, dtype=np.float64)), x)

    def exp(self, x: Array) -> Array:
        return self.ca.exp(x)

    def log(self, x: Array) -> Array:
        return self.ca.log(x)

    def tanh(self, x: Array) -> Array:
        return self.ca.tanh(x)

    def abs(self, x: Array) -> Array:
        return self.ca.fabs(x)

    def maximum(self, a: Array, b: float) -> Array:
        return self.ca.fmax(a, b)

    def vcat(self, parts: list[Array]) -> Array:
        return self.ca.vertcat(*parts)

    def sum_rows(self, x: Array) -> Array:
        return self.ca.sum1(x)

    def max_rows(self, x: Array) -> Array:
        return self.ca.mmax(x) if x.shape[0] > 1 else x

    def const(self, value: np.ndarray, like: Array) -> Array:
        return self.ca.DM(np.asarray(value, dtype=np.float64))


def softplus(ops: Any, x: Array) -> Array:
    """log(1 + eˣ) without overflow, spelled the same in every back-end."""
    return ops.maximum(x, 0.0) + ops.log(1.0 + ops.exp(-ops.abs(x)))


def sigmoid(ops: Any, x: Array) -> Array:
    """1 / (1 + e⁻ˣ) through tanh, which no back-end overflows."""
    return 0.5 * (1.0 + ops.tanh(0.5 * x))
