"""Causal linear IIR filters shared by the batch and streaming paths.

A filter is its discrete coefficients (``b``, ``a``, normalised ``a[0] = 1``). The batch path
runs :func:`scipy.signal.lfilter` over a whole array; the streaming path keeps the filter's
state and steps it one sample at a time with the same recursion, so both give the same
numbers for the same input. The initial state is the steady state for the first input
(a filter starts "settled" on its first sample, not from zero) unless the filter says
otherwise (``settle=False``: it starts from rest, for inputs such as rates whose first value
says nothing about their past).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import bilinear, lfilter, lfilter_zi


@dataclass(frozen=True)
class Iir:
    """Discrete transfer function ``b(z) / a(z)`` (``a[0] == 1``); ``settle``: start in the
    steady state of the first input (else from rest)."""

    b: np.ndarray
    a: np.ndarray
    settle: bool = True

    def run(self, x: np.ndarray) -> np.ndarray:
        """Filter a whole signal (N,) or (N, k) along axis 0, starting settled on x[0]."""
        x = np.asarray(x, dtype=float)
        if x.shape[0] == 0:
            return x.copy()
        zi = lfilter_zi(self.b, self.a) if self.settle else np.zeros(len(self.a) - 1)
        zi = zi.reshape((-1,) + (1,) * (x.ndim - 1)) * (x[0] if self.settle else 1.0)
        zi = np.broadcast_to(zi, (zi.shape[0],) + x.shape[1:]).copy()
        y, _ = lfilter(self.b, self.a, x, axis=0, zi=zi)
        return y

    def stepper(self) -> IirStepper:
        return IirStepper(self)


class IirStepper:
    """One filter's running state: ``step(x)`` takes one sample (scalar or (k,)) and returns
    the filtered one; the first sample settles the state (as :meth:`Iir.run` does)."""

    def __init__(self, f: Iir) -> None:
        self.b = np.asarray(f.b, dtype=float)
        self.a = np.asarray(f.a, dtype=float)
        self._zi_unit = lfilter_zi(self.b, self.a) if f.settle else np.zeros(len(self.a) - 1)
        self.z: np.ndarray | None = None

    def step(self, x: np.ndarray | float) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if self.z is None:
            self.z = np.multiply.outer(self._zi_unit, x)
        # transposed direct form II, the recursion lfilter uses
        y = self.b[0] * x + self.z[0]
        n = self.z.shape[0]
        for i in range(n - 1):
            self.z[i] = self.b[i + 1] * x + self.z[i + 1] - self.a[i + 1] * y
        self.z[n - 1] = self.b[n] * x - self.a[n] * y
        return y


def lowpass1(tau_s: float, dt_s: float) -> Iir:
    """First-order low-pass ``1 / (tau s + 1)`` at sample period ``dt_s`` (s), backward-Euler
    form ``y[k] = y[k-1] + beta (x[k] - y[k-1])``, ``beta = dt / (tau + dt)``; ``tau_s <= 0``
    passes the signal through."""
    if tau_s <= 0.0:
        return Iir(np.array([1.0, 0.0]), np.array([1.0, 0.0]))
    beta = dt_s / (tau_s + dt_s)
    return Iir(np.array([beta, 0.0]), np.array([1.0, -(1.0 - beta)]))


def complementary2(omega_radps: float, zeta: float, dt_s: float) -> tuple[Iir, Iir]:
    """Second-order complementary filter for an angle from an absolute reference (low
    frequencies) and a rate (high frequencies), Tustin-discretized at ``dt_s`` (s):

        angle = (2 zeta w s + w^2) / D(s) * reference + s / D(s) * rate,
        D(s) = s^2 + 2 zeta w s + w^2.

    The two parts add up to 1 on a consistent angle/rate pair, and a constant rate bias
    leaves no steady-state angle error (the reason for second order rather than first).
    The rate part starts from rest, so the angle starts at the first reference value.

    Returns (reference filter, rate filter); the angle is the sum of their outputs.
    """
    fs = 1.0 / dt_s
    den = [1.0, 2.0 * zeta * omega_radps, omega_radps**2]
    br, ar = bilinear([2.0 * zeta * omega_radps, omega_radps**2], den, fs)
    bg, ag = bilinear([1.0, 0.0], den, fs)
    return (Iir(np.asarray(br), np.asarray(ar)),
            Iir(np.asarray(bg), np.asarray(ag), settle=False))


class IirBank:
    """A filter's running state over ``k`` channels in plain floats: the streaming path's
    per-sample cost is Python arithmetic, not numpy calls on 3-element arrays. Same
    recursion and start as :class:`IirStepper`."""

    def __init__(self, f: Iir, k: int) -> None:
        self.b = [float(v) for v in f.b]
        self.a = [float(v) for v in f.a]
        self.zi_unit = ([float(v) for v in lfilter_zi(f.b, f.a)] if f.settle
                        else [0.0] * (len(self.a) - 1))
        self.k = k
        self.z: list[list[float]] | None = None

    def step(self, x: list[float]) -> list[float]:
        b, a = self.b, self.a
        if self.z is None:
            self.z = [[u * xj for xj in x] for u in self.zi_unit]
        z = self.z
        n = len(z)
        out = []
        for j in range(self.k):
            xj = x[j]
            y = b[0] * xj + z[0][j]
            for i in range(n - 1):
                z[i][j] = b[i + 1] * xj + z[i + 1][j] - a[i + 1] * y
            z[n - 1][j] = b[n] * xj - a[n] * y
            out.append(y)
        return out
