"""GPS position-error model identification from a stationary capture, or from any run with a
reference track at the antenna (paper Section II.B).

Each horizontal axis's error about its long-run mean is treated as the output of a linear
stochastic system and identified with the data-driven stochastic subspace algorithm of
van Overschee and De Moor: block Hankel matrices of the 1 Hz series (``i`` past and ``i``
future rows), an LQ factorization, the orthogonal projection of the future outputs onto the
past, its SVD (the order-``n`` observability matrix), state sequences and least squares for
``A_d``, ``C`` and the noise covariances. The discrete model is then written in the receiver
file's continuous form, eq. (1)-(2):

- ``A_c = logm(A_d) / dt``;
- ``B``: only the output spectrum is identifiable, so ``B`` is the rank-1 continuous driving
  vector whose model reproduces the identified output autocovariances
  ``Lambda_k = C A_d^(k-1) G`` for ``k >= 1`` (``A_c P + P A_c^T + B B^T = 0``,
  ``A_d P C^T = G``); the start for that small fit is the dominant factor of the continuous
  covariance ``Q_c`` whose discretization (Van Loan) equals the innovation model's state
  noise ``K R_e K^T``;
- the white part: ``Lambda_0 - C P C^T`` (the receiver file's ``white_noise_sigma_m``).

On a run with a reference (moving or not) the series identified is the receiver's own
error: each fix minus the reference interpolated at its time
(:func:`agrinav.reference_error.reference_error`). A moving run without a reference
cannot be identified: the motion and the slow error are both in the fixes, and a track
smoothed from the fixes themselves keeps exactly the slow error that is to be found
(IMU-free smoothing is not a reference).

All functions here are pure: arrays in, typed results out; the CLI reads the files (the
generic receiver's figures for what is not identified are loaded when none are given).
One cohesive thing: the subspace identification of one error series and its writing as a
receiver model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrinav.accuracy import cep95_m
from agrinav.config import GENERIC_RECEIVER, AxisNoiseModel, ReceiverModel, load_receiver
from agrinav.errors import EstimationError, InputError
from agrinav.preprocess.gps import fix_interval_s

DEFAULT_ORDER = 3
DEFAULT_DT_S = 1.0
DEFAULT_MAX_GAP_S = 5.0
DEFAULT_HANKEL_ROWS = 60


@dataclass(frozen=True)
class UniformSeries:
    """A series resampled onto a uniform grid, cut at outage gaps.

    Attributes:
        segments: list of (K_s, m) arrays, one per gap-free stretch, sampled every ``dt_s``.
        dt_s: grid step, s.
        outage_gaps: number of gaps longer than the allowed maximum (the series is cut there).
        filled_gaps: number of short gaps bridged by linear interpolation.
        short_segments: stretches dropped because they were too short to use.
        nonfinite: input samples skipped for a NaN/inf time or value.
    """

    segments: list[np.ndarray]
    dt_s: float
    outage_gaps: int
    filled_gaps: int
    short_segments: int
    nonfinite: int = 0

    @property
    def n_samples(self) -> int:
        return int(sum(s.shape[0] for s in self.segments))


def resample_uniform(t_s: np.ndarray, values: np.ndarray, dt_s: float = DEFAULT_DT_S,
                     max_gap_s: float = DEFAULT_MAX_GAP_S,
                     min_segment: int = 2) -> UniformSeries:
    """Resample an irregular series onto a uniform grid; gaps longer than ``max_gap_s`` cut
    it into segments (counted), shorter ones are bridged by linear interpolation.

    Args:
        t_s: (K,) sample times, s, increasing.
        values: (K,) or (K, m) samples.
        dt_s: grid step, s.
        max_gap_s: longest gap that is interpolated, s.
        min_segment: segments with fewer grid points are dropped (counted).
    """
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(values, dtype=float)
    v2 = v.reshape(v.shape[0], -1)
    if t.ndim != 1 or t.shape[0] != v2.shape[0]:
        raise InputError("resample: times and values differ in length")
    ok = np.isfinite(t) & np.all(np.isfinite(v2), axis=1)
    nonfinite = int((~ok).sum())
    t, v2 = t[ok], v2[ok]
    if t.size and np.any(np.diff(t) <= 0):
        raise InputError("resample: times must be strictly increasing")
    if dt_s <= 0:
        raise InputError(f"resample: dt must be > 0 s, got {dt_s}")
    gaps = np.diff(t)
    cut = np.flatnonzero(gaps > max_gap_s)
    filled = int(np.sum((gaps > 1.5 * dt_s) & (gaps <= max_gap_s)))
    bounds = np.concatenate([[0], cut + 1, [t.size]])
    segs: list[np.ndarray] = []
    short = 0
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        if b - a < 2:
            short += int(b > a)
            continue
        grid = np.arange(t[a], t[b - 1] + 1e-9 * dt_s, dt_s)
        if grid.size < min_segment:
            short += 1
            continue
        seg = np.column_stack([np.interp(grid, t[a:b], v2[a:b, k]) for k in range(v2.shape[1])])
        segs.append(seg if v.ndim > 1 else seg[:, 0])
    return UniformSeries(segs, float(dt_s), int(cut.size), filled, short, nonfinite)


@dataclass(frozen=True)
class DiscreteStochasticModel:
    """Innovation form ``x+ = A x + K e``, ``y = C x + e``, ``var(e) = Re`` (scalar output).

    Attributes:
        A: (n, n); C: (n,); K: (n,); Re: innovation variance, m^2.
        G: (n,) ``E[x_{k+1} y_k]``, m; Lambda0: output variance, m^2.
        dt_s: sample period, s.
        singular_values: of the weighted projection (order selection aid).
        stabilized: poles that were pulled inside the unit circle.
    """

    A: np.ndarray
    C: np.ndarray
    K: np.ndarray
    Re: float
    G: np.ndarray
    Lambda0: float
    dt_s: float
    singular_values: np.ndarray
    stabilized: int

    def autocovariance(self, max_lag: int) -> np.ndarray:
        """Output autocovariance Lambda_0..Lambda_max_lag, m^2."""
        out = np.empty(max_lag + 1)
        out[0] = self.Lambda0
        v = self.G.copy()
        for k in range(1, max_lag + 1):  # tiny recursion, n x n
            out[k] = self.C @ v
            v = self.A @ v
        return out


def _hankel(segments: list[np.ndarray], rows: int) -> np.ndarray:
    """Block Hankel matrix (2 rows x J) of scalar segments, columns from every segment."""
    blocks = []
    for s in segments:
        j = s.shape[0] - 2 * rows + 1
        if j < 1:
            continue
        blocks.append(np.lib.stride_tricks.sliding_window_view(s, j)[: 2 * rows])
    if not blocks:
        raise EstimationError(f"identify: no stretch is longer than {2 * rows} samples")
    return np.concatenate(blocks, axis=1)


def _stabilize(a: np.ndarray, radius: float = 0.9999) -> tuple[np.ndarray, int]:
    """Pull eigenvalues outside ``radius`` back inside (a short series can give them)."""
    w, v = np.linalg.eig(a)
    bad = np.abs(w) >= radius
    if not np.any(bad):
        return a, 0
    w = np.where(bad, w / np.abs(w) * radius, w)
    return np.real(v @ np.diag(w) @ np.linalg.inv(v)), int(bad.sum())


def _innovation_form(a: np.ndarray, c: np.ndarray, q: np.ndarray, s: np.ndarray,
                     r: float) -> tuple[np.ndarray, float]:
    """Kalman predictor gain and innovation variance of ``x+ = A x + w, y = C x + v``."""
    from scipy.linalg import solve_discrete_are

    cc = c.reshape(1, -1)
    try:
        p = solve_discrete_are(a.T, cc.T, q, np.array([[r]]), s=s.reshape(-1, 1))
    except (np.linalg.LinAlgError, ValueError):
        raise EstimationError("identify: the identified noise covariances admit no "
                              "Kalman predictor (try a lower --order)") from None
    re = float((cc @ p @ cc.T).item() + r)
    k = ((a @ p @ cc.T).reshape(-1) + s.reshape(-1)) / re
    return k, re


def subspace_identify(segments: list[np.ndarray], order: int = DEFAULT_ORDER,
                      rows: int | None = None, dt_s: float = DEFAULT_DT_S
                      ) -> DiscreteStochasticModel:
    """Stochastic subspace identification of a scalar, zero-mean output series.

    Args:
        segments: uniform, gap-free stretches of the output (m), all with step ``dt_s``.
        order: state dimension n.
        rows: block rows ``i`` of the past/future Hankel halves (default: 60, reduced to fit
            short data; at least ``order + 1``).
        dt_s: sample period, s.

    Raises:
        EstimationError: too little data for the order, or a degenerate series.
    """
    segs = [np.asarray(s, dtype=float).reshape(-1) for s in segments]
    longest = max((s.size for s in segs), default=0)
    if order < 1:
        raise InputError(f"identify: order must be >= 1, got {order}")
    i = rows if rows is not None else min(DEFAULT_HANKEL_ROWS, max(order + 1, longest // 6))
    if i < order + 1:
        raise InputError(f"identify: Hankel rows ({i}) must exceed the order ({order})")
    if longest < 3 * i:
        raise EstimationError(
            f"identify: the longest gap-free stretch has {longest} samples; order {order} "
            f"with {i} Hankel rows needs at least {3 * i} (lower --order or use a longer "
            f"capture)")
    h = _hankel(segs, i)
    j = h.shape[1]
    h = h / np.sqrt(j)
    # LQ factorization H = L Q; only L is needed (Q has orthonormal rows), and L L^T = H H^T,
    # so L is the Cholesky factor of the small Gram matrix (far cheaper than a QR of the
    # long H^T); QR when the Gram matrix is numerically singular.
    try:
        lo = np.linalg.cholesky(h @ h.T)
    except np.linalg.LinAlgError:
        lo = np.linalg.qr(h.T, mode="r").T
    lam0 = float(np.mean(np.concatenate(segs) ** 2))
    if not np.isfinite(lam0) or lam0 <= 0:
        raise EstimationError("identify: the error series is constant (no variation to model)")
    lf = lo[i:2 * i, :i]  # Yf / Yp = lf Q[:i]
    u, sv, _ = np.linalg.svd(lf)
    if sv[0] <= 0 or sv[min(order, sv.size) - 1] <= 1e-12 * sv[0]:
        raise EstimationError(f"identify: the data do not support order {order} "
                              f"(singular values {np.array2string(sv[:order + 1], precision=3)})")
    gam = u[:, :order] * np.sqrt(sv[:order])
    gam_m = gam[:-1]
    # State sequences X_i = pinv(Gamma_i) Yf/Yp and X_{i+1} = pinv(Gamma_{i-1}) Yf-/Yp+,
    # written as coefficients in the orthonormal row basis Q[:i+1].
    xi = np.zeros((order, i + 1))
    xi[:, :i] = np.linalg.pinv(gam) @ lf
    xi1 = np.linalg.pinv(gam_m) @ lo[i + 1:2 * i, :i + 1]
    yii = lo[i, :i + 1]
    lhs = np.vstack([xi1, yii[None, :]])
    sol, *_ = np.linalg.lstsq(xi.T, lhs.T, rcond=None)
    ac = sol.T
    a, c = ac[:order], ac[order]
    res = lhs - ac @ xi
    cov = res @ res.T
    q, s, r = cov[:order, :order], cov[:order, order], float(cov[order, order])
    a, n_stab = _stabilize(a)
    k, re = _innovation_form(a, c, q + 1e-12 * np.eye(order) * lam0, s, max(r, 1e-12 * lam0))
    # Lambda_k = C A^(k-1) G; G from the innovation form keeps the model positive real.
    sig = _lyap_discrete(a, np.outer(k, k) * re)
    g = a @ sig @ c + k * re
    lam0_model = float(c @ sig @ c + re)
    return DiscreteStochasticModel(a, c, k, re, g, lam0_model, dt_s, sv, n_stab)


def _lyap_discrete(a: np.ndarray, q: np.ndarray) -> np.ndarray:
    from scipy.linalg import solve_discrete_lyapunov

    return solve_discrete_lyapunov(a, q)


def _van_loan_matrix(a_c: np.ndarray, dt_s: float) -> np.ndarray:
    """Linear map vec(Qc) -> vec(Qd) of Qd = int_0^dt e^{A s} Qc e^{A^T s} ds (n^2 x n^2)."""
    from scipy.linalg import expm

    n = a_c.shape[0]
    # vec(Qd) = int (E kron E) ds vec(Qc) with E = e^{A s}; (E kron E) = e^{(A (+) A) s}.
    ks = np.kron(a_c, np.eye(n)) + np.kron(np.eye(n), a_c)
    m = np.zeros((2 * n * n, 2 * n * n))
    m[:n * n, :n * n] = ks
    m[:n * n, n * n:] = np.eye(n * n)
    return expm(m * dt_s)[:n * n, n * n:]


def to_continuous(model: DiscreteStochasticModel) -> tuple[AxisNoiseModel, float]:
    """Continuous form of an identified model, eq. (1)-(2): (A_c, B, C) and the white-noise
    standard deviation (m) that completes the output variance.

    Raises:
        EstimationError: a pole on the negative real axis (no real matrix logarithm).
    """
    from scipy.linalg import logm, solve_continuous_lyapunov
    from scipy.optimize import least_squares

    a_d, c, dt = model.A, model.C, model.dt_s
    n = a_d.shape[0]
    w = np.linalg.eigvals(a_d)
    if np.any((np.abs(w.imag) < 1e-9) & (w.real <= 0)):
        raise EstimationError("identify: a discrete pole lies on the negative real axis; "
                              "no continuous equivalent (try a lower --order)")
    a_c = logm(a_d) / dt
    if np.max(np.abs(np.imag(a_c))) > 1e-6 * max(1.0, np.max(np.abs(a_c))):
        raise EstimationError("identify: the matrix logarithm of A_d is not real")
    a_c = np.real(a_c)
    # Start: continuous Qc whose discretization is the innovation state noise K Re K^T.
    qd = np.outer(model.K, model.K) * model.Re
    qc = np.linalg.solve(_van_loan_matrix(a_c, dt), qd.reshape(-1)).reshape(n, n)
    qc = 0.5 * (qc + qc.T)
    ev, evec = np.linalg.eigh(qc)
    b0 = evec[:, -1] * np.sqrt(max(ev[-1], 1e-12))
    # Match the identified output autocovariance for k >= 1: A_d P C^T = G.
    target_pc = np.linalg.solve(a_d, model.G)
    scale = max(np.linalg.norm(target_pc), 1e-12)

    def resid(b: np.ndarray) -> np.ndarray:
        p = solve_continuous_lyapunov(a_c, -np.outer(b, b))
        return (p @ c - target_pc) / scale

    best = None
    for start in (b0, -b0, np.roll(b0, 1), evec[:, 0] * np.linalg.norm(b0)):
        sol = least_squares(resid, start, method="lm", xtol=1e-12, ftol=1e-12)
        if best is None or sol.cost < best.cost:
            best = sol
    b = best.x
    axis = AxisNoiseModel(A=a_c, B=b, C=np.asarray(c, dtype=float))
    white_var = model.Lambda0 - axis.stationary_sigma_m() ** 2
    return axis, float(np.sqrt(max(white_var, 0.0)))


@dataclass(frozen=True)
class AxisIdentification:
    """One axis: the continuous model, the white part and figures for the summary.

    Attributes:
        model: continuous (A, B, C), eq. (1)-(2).
        white_sigma_m: white-noise standard deviation, m.
        discrete: the identified discrete innovation model.
        mean_m: the axis's long-run mean that was removed, m (global frame).
        sigma_m: sample standard deviation about the mean, m.
        fit_rms_rel: RMS mismatch of the continuous model's autocovariance against the
            sample autocovariance over lags 0..300 s, relative to the variance.
    """

    model: AxisNoiseModel
    white_sigma_m: float
    discrete: DiscreteStochasticModel
    mean_m: float
    sigma_m: float
    fit_rms_rel: float


def sample_autocovariance(segments: list[np.ndarray], max_lag: int) -> np.ndarray:
    """Biased sample autocovariance of zero-mean segments, lags 0..max_lag (m^2)."""
    num = np.zeros(max_lag + 1)
    den = 0
    for s in segments:
        s = np.asarray(s, dtype=float)
        n = s.size
        if n == 0:
            continue
        nfft = int(2 ** np.ceil(np.log2(2 * n)))
        f = np.fft.rfft(s, nfft)
        ac = np.fft.irfft(f * np.conj(f), nfft)[: max_lag + 1]
        m = min(max_lag + 1, n)
        num[:m] += ac[:m]
        den += n
    return num / max(den, 1)


def model_autocovariance(axis: AxisNoiseModel, lags_s: np.ndarray,
                         white_sigma_m: float = 0.0) -> np.ndarray:
    """Output autocovariance of the continuous model at lags (s), m^2:
    ``C e^{A tau} P C^T`` plus the white variance at lag 0."""
    from scipy.linalg import expm

    p = axis.stationary_covariance()
    lags = np.asarray(lags_s, dtype=float)
    if lags.size > 2 and np.allclose(np.diff(lags), lags[1] - lags[0]):
        # uniform lags: one matrix exponential, then powers (n x n, a few hundred steps)
        step = expm(axis.A * float(lags[1] - lags[0]))
        v = expm(axis.A * float(lags[0])) @ p @ axis.C
        out = np.empty(lags.size)
        for k in range(lags.size):
            out[k] = axis.C @ v
            v = step @ v
    else:
        out = np.array([axis.C @ expm(axis.A * float(t)) @ p @ axis.C for t in lags])
    out[np.asarray(lags_s) == 0] += white_sigma_m ** 2
    return out


def model_psd(axis: AxisNoiseModel, freq_hz: np.ndarray) -> np.ndarray:
    """Two-sided power spectral density of the continuous colored part, m^2/Hz:
    ``|C (j w I - A)^-1 B|^2``."""
    n = axis.order
    out = np.empty(len(freq_hz))
    for k, f in enumerate(np.asarray(freq_hz, dtype=float)):
        h = axis.C @ np.linalg.solve(2j * np.pi * f * np.eye(n) - axis.A, axis.B)
        out[k] = float(abs(h) ** 2)
    return out


def time_constants(axis: AxisNoiseModel) -> list[tuple[float, float]]:
    """Poles as (time constant s, period s or inf), slowest first."""
    w = np.linalg.eigvals(axis.A)
    out = []
    for lam in w:
        if lam.imag < -1e-12:
            continue
        tau = -1.0 / lam.real if lam.real < 0 else float("inf")
        period = 2 * np.pi / lam.imag if abs(lam.imag) > 1e-12 else float("inf")
        out.append((float(tau), float(period)))
    return sorted(out, key=lambda x: -x[0])


def identify_axis(segments: list[np.ndarray], order: int = DEFAULT_ORDER,
                  dt_s: float = DEFAULT_DT_S, rows: int | None = None) -> AxisIdentification:
    """Identify one axis from uniform segments of its position (m): the long-run mean is
    removed, the subspace model identified and converted to continuous time."""
    allv = np.concatenate([np.asarray(s, dtype=float) for s in segments])
    mean = float(np.mean(allv))
    zs = [np.asarray(s, dtype=float) - mean for s in segments]
    disc = subspace_identify(zs, order=order, rows=rows, dt_s=dt_s)
    axis, white = to_continuous(disc)
    lags = min(300, max(1, max(z.size for z in zs) // 4))
    emp = sample_autocovariance(zs, lags)
    mod = model_autocovariance(axis, np.arange(lags + 1) * dt_s, white)
    fit = float(np.sqrt(np.mean((emp - mod) ** 2)) / max(emp[0], 1e-300))
    return AxisIdentification(axis, white, disc, mean, float(np.std(allv)), fit)


@dataclass(frozen=True)
class Identification:
    """Result of :func:`identify_receiver`: the receiver model and what went into it.

    Attributes:
        receiver: the model in the ``data/receivers/`` format.
        x, y: per-axis results (East, North).
        n_samples: grid samples used; outage_gaps, filled_gaps, short_segments: gap counts;
        nonfinite: fixes skipped for NaN/inf values.
        cep95_m: 95% radius of the horizontal error, m: about the reference position when
            one was given (the paper's figure), else about the long-run mean.
        about_reference: whether ``cep95_m`` is about the reference.
        duration_s: span of the data, s.
    """

    receiver: ReceiverModel
    x: AxisIdentification
    y: AxisIdentification
    n_samples: int
    outage_gaps: int
    filled_gaps: int
    short_segments: int
    cep95_m: float
    duration_s: float
    about_reference: bool = False
    nonfinite: int = 0

    def summary(self) -> str:
        def poles(a: AxisIdentification) -> str:
            parts = []
            for tau, per in time_constants(a.model):
                parts.append(f"{tau:.1f} s" + ("" if not np.isfinite(per) else
                                               f" (period {per:.1f} s)"))
            return ", ".join(parts)

        stab = self.x.discrete.stabilized + self.y.discrete.stabilized
        return (f"order {self.x.model.order}; x poles {poles(self.x)}; y poles "
                f"{poles(self.y)}; 95% radius {self.cep95_m:.2f} m "
                f"{'about the reference' if self.about_reference else 'about the mean'} over "
                f"{self.duration_s / 3600:.2f} h ({self.n_samples} samples, "
                f"{self.outage_gaps} outage gaps skipped"
                + (f", {self.nonfinite} non-finite fixes skipped" if self.nonfinite else "")
                + ")" + (f"; {stab} unstable poles pulled inside the unit circle (the capture "
                         f"is too short or drifts)" if stab else ""))


def identify_receiver(t_s: np.ndarray, pos_en_m: np.ndarray, *, order: int = DEFAULT_ORDER,
                      name: str = "identified", dt_s: float = DEFAULT_DT_S,
                      max_gap_s: float = DEFAULT_MAX_GAP_S, rows: int | None = None,
                      alt_m: np.ndarray | None = None, hdop: np.ndarray | None = None,
                      vdop: np.ndarray | None = None,
                      reference_en_m: np.ndarray | None = None,
                      source: str = "", series: str = "",
                      defaults: ReceiverModel | None = None) -> Identification:
    """Identify a receiver's horizontal error model from a stationary capture (positions),
    or from a run's error against its reference (``pos_en_m`` the error, ``reference_en_m``
    zero, ``series`` saying so).

    Args:
        t_s: (K,) fix times, s (increasing).
        pos_en_m: (K, 2) East/North antenna positions in a projected frame, m.
        order: model order per axis.
        name: receiver name written into the model.
        dt_s: grid step of the error series, s (the paper: 1 Hz).
        max_gap_s: gaps up to this are interpolated; longer ones cut the series, s.
        rows: Hankel block rows (default: automatic).
        alt_m, hdop, vdop: (K,) optional, for the altitude and DOP figures.
        reference_en_m: (2,) true antenna position, m, if known: the per-run bias is then
            the mean's offset from it; without it the bias is not observable and the
            default figure is kept (said in the note).
        source: file name for the note.
        series: what ``pos_en_m`` is, for the note (default: a stationary capture).
        defaults: the figures that are not identified (course delay, speed and course
            noise, white decorrelation, altitude bias; the bias without a reference);
            default the generic receiver's (``data/receivers/generic.json``).
    """
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(pos_en_m, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] != t.shape[0]:
        raise InputError("identify: expected (K, 2) East/North positions matching the times")
    if t.size < 4:
        raise InputError(f"identify: {source or 'input'} has only {t.size} usable fixes")
    ser = resample_uniform(t, p, dt_s=dt_s, max_gap_s=max_gap_s)
    if not ser.segments:
        raise InputError(f"identify: {source or 'input'} has no gap-free stretch to use")
    x = identify_axis([s[:, 0] for s in ser.segments], order, dt_s, rows)
    y = identify_axis([s[:, 1] for s in ser.segments], order, dt_s, rows)
    err = np.concatenate(ser.segments) - np.array([x.mean_m, y.mean_m])
    r95 = cep95_m(err)
    if reference_en_m is not None:
        r95 = cep95_m(np.concatenate(ser.segments) - np.asarray(reference_en_m, dtype=float))
    if defaults is None:
        defaults = load_receiver(GENERIC_RECEIVER)
    bias = defaults.bias_sigma_m
    bias_note = (f"bias_sigma_m is {defaults.name}'s (no reference position: the bias is "
                 f"unobservable)")
    if reference_en_m is not None:
        off = np.array([x.mean_m, y.mean_m]) - np.asarray(reference_en_m, dtype=float)
        bias = float(np.sqrt(np.mean(off ** 2)))
        bias_note = (f"bias_sigma_m from this run's mean offset from the reference "
                     f"({off[0]:+.2f}, {off[1]:+.2f}) m: one sample, a rough figure")
    alt_sigma, alt_tau = defaults.altitude_sigma_m, defaults.altitude_tau_s
    if alt_m is not None:
        a = np.asarray(alt_m, dtype=float)
        aser = resample_uniform(t, a, dt_s=dt_s, max_gap_s=max_gap_s)
        if aser.segments:
            zs = [s - np.mean(np.concatenate(aser.segments)) for s in aser.segments]
            acv = sample_autocovariance(zs, min(3600, max(z.size for z in zs) - 1))
            if acv[0] > 0:
                alt_sigma = float(np.sqrt(acv[0]))
                below = np.flatnonzero(acv < acv[0] / np.e)
                if below.size:
                    alt_tau = float(below[0] * dt_s)

    def rng(v: np.ndarray | None, d: tuple[float, float]) -> tuple[float, float]:
        if v is None:
            return d
        v = np.asarray(v, dtype=float)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return d
        return (float(np.percentile(v, 1)), float(np.percentile(v, 99)))

    note = (f"identified by agrinav identify (stochastic subspace, order {order}, "
            f"dt {dt_s:g} s) from {series or 'a stationary capture'}"
            f"{', ' + source if source else ''} ({t[-1] - t[0]:.0f} s, fix interval "
            f"{fix_interval_s(t):.3g} s); B is in m/sqrt(s) for unit white noise "
            f"(driving_noise_scale 1); {bias_note}; course_delay_s, speed_sigma_mps, "
            f"course_sigma_deg, white_decorrelation_s and altitude_bias_sigma_m are "
            f"{defaults.name}'s, not identified")
    rec = ReceiverModel(
        name=name, x=x.model, y=y.model, driving_noise_scale=1.0,
        course_delay_s=defaults.course_delay_s,
        white_decorrelation_s=defaults.white_decorrelation_s,
        speed_sigma_mps=defaults.speed_sigma_mps, course_sigma_deg=defaults.course_sigma_deg,
        white_noise_sigma_m=float(np.sqrt(0.5 * (x.white_sigma_m ** 2 + y.white_sigma_m ** 2))),
        bias_sigma_m=bias, altitude_sigma_m=alt_sigma, altitude_tau_s=alt_tau,
        altitude_bias_sigma_m=defaults.altitude_bias_sigma_m,
        hdop_range=rng(hdop, defaults.hdop_range), vdop_range=rng(vdop, defaults.vdop_range),
        cep95_m=r95, note=note,
    )
    return Identification(rec, x, y, ser.n_samples, ser.outage_gaps, ser.filled_gaps,
                          ser.short_segments, r95, float(t[-1] - t[0]),
                          reference_en_m is not None, ser.nonfinite)
