r"""The scanning circle: ellipse fit, positions to phases and back, phase reference and drift.

Sweep model
-----------
The RF deflector moves the photoelectron spot along

.. math:: x = x_0 + a_x \cos\psi, \qquad y = y_0 + a_y \sin(\psi + \delta),
          \qquad \psi = 2\pi(\Phi + \Phi_{ref}),

with the sweep phase :math:`\Phi \in [0, 1)` of the RF period; unequal amplitudes and the x/y
phase error :math:`\delta` make an ellipse. For :math:`\cos\delta > 0` the sweep runs
counter-clockwise (``delta`` in (-pi/2, pi/2)), for :math:`\cos\delta < 0` clockwise.

Inverse (:func:`phase_from_xy`). With :math:`u = (x - x_0)/a_x = \cos\psi` and
:math:`v = (y - y_0)/a_y = \sin\psi\cos\delta + \cos\psi\sin\delta`,

.. math:: \psi = \operatorname{atan2}\big((v - u\sin\delta)/\cos\delta,\; u\big),

the exact inverse on the curve; it is *not* the polar angle around the centre, which differs
from :math:`\psi` by up to :math:`\arctan` of the axis ratio minus 45 degrees. Off the curve it
is the polar angle after the affine map that turns the ellipse into the unit circle.

Fit (:func:`fit_ellipse`). A direct algebraic conic fit constrained to ellipses (Fitzgibbon,
Pilu & Fisher 1999, in the numerically stable form of Halir & Flusser 1998) on centred and
scaled coordinates gives the start; it is converted to the sweep parameters through the
centred conic :math:`A X^2 + B XY + C Y^2 = 1` with :math:`A = 1/(a_x\cos\delta)^2`,
:math:`C = 1/(a_y\cos\delta)^2`, :math:`B = -2\sin\delta/(a_x a_y\cos^2\delta)`, and refined by
orthogonal-distance least squares (``scipy.optimize.least_squares``; foot points by Newton
iterations, analytic Jacobian by the envelope theorem). The covariance is
:math:`s^2 (J^T J)^{-1}` with :math:`s^2` the residual variance. Positions alone cannot tell
the sense of rotation: say ``clockwise=True`` for a clockwise sweep.

Units: positions in mm, angles in rad, phases in periods, times in ns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from rfpmt.calib.cycles import circular_mean, circular_spread, wrap
from rfpmt.calib.errors import CircleFitError, PhysicsValueError
from rfpmt.core.typing import FloatArray, IntArray

PARAMETERS: Final = ("x0", "y0", "ax", "ay", "delta")
"""Order of the fit parameters in ``covariance`` of :class:`EllipseFit`."""


@dataclass(frozen=True)
class SweepEllipse:
    """Geometry of the scanning ellipse.

    Attributes
    ----------
    x0, y0 : float
        Centre, mm.
    ax, ay : float
        Amplitudes along x and y, mm (> 0).
    delta : float
        x/y phase error, rad; ``cos(delta) > 0`` counter-clockwise, ``< 0`` clockwise.
    """

    x0: float
    y0: float
    ax: float
    ay: float
    delta: float

    def __post_init__(self) -> None:
        for name in PARAMETERS:
            if not math.isfinite(getattr(self, name)):
                msg = f"{name}={getattr(self, name)!r} must be finite"
                raise PhysicsValueError(msg)
        if not (self.ax > 0.0 and self.ay > 0.0):
            msg = f"ax={self.ax!r}, ay={self.ay!r} mm must both be > 0"
            raise PhysicsValueError(msg)
        if abs(math.cos(self.delta)) < 1e-9:
            msg = f"delta={self.delta!r} rad degenerates the ellipse to a line (cos(delta) = 0)"
            raise PhysicsValueError(msg)

    @property
    def clockwise(self) -> bool:
        """True if the sweep runs clockwise."""
        return math.cos(self.delta) < 0.0

    @property
    def mean_radius(self) -> float:
        """RMS distance of the sweep from the centre over one period, mm."""
        return math.sqrt(0.5 * (self.ax**2 + self.ay**2))


@dataclass(frozen=True)
class EllipseFit:
    """Result of :func:`fit_ellipse_with_covariance`.

    Attributes
    ----------
    ellipse : SweepEllipse
        Best-fit geometry.
    covariance : ndarray, shape (5, 5)
        Covariance of (x0, y0, ax, ay, delta) in mm and rad.
    residual_rms : float
        RMS orthogonal distance of the points from the ellipse, mm.
    n_points : int
        Points used.
    """

    ellipse: SweepEllipse
    covariance: FloatArray
    residual_rms: float
    n_points: int

    @property
    def errors(self) -> dict[str, float]:
        """Standard errors by parameter name."""
        return dict(zip(PARAMETERS, np.sqrt(np.diag(self.covariance)).tolist(), strict=True))


def _coordinates(x: npt.ArrayLike, y: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    xs = np.asarray(x, dtype=np.float64)
    ys = np.asarray(y, dtype=np.float64)
    if xs.shape != ys.shape:
        msg = f"x and y must have the same shape; got {xs.shape} and {ys.shape}"
        raise PhysicsValueError(msg)
    if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ys))):
        msg = "x and y must be finite positions in mm"
        raise PhysicsValueError(msg)
    return xs, ys


def xy_from_phase(
    phase: npt.ArrayLike, ellipse: SweepEllipse, phase_ref: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """Point on the ellipse at a sweep phase.

    Parameters
    ----------
    phase : array_like
        Sweep phase in periods (any real value; only its fractional part matters).
    ellipse : SweepEllipse
        Sweep geometry.
    phase_ref : float
        Phase reference, periods: the sweep angle is ``2 pi (phase + phase_ref)``.

    Returns
    -------
    x, y : ndarray
        Positions, mm, shape of ``phase``.
    """
    psi = 2.0 * np.pi * (np.asarray(phase, dtype=np.float64) + phase_ref)
    return (
        ellipse.x0 + ellipse.ax * np.cos(psi),
        ellipse.y0 + ellipse.ay * np.sin(psi + ellipse.delta),
    )


def phase_from_xy(
    x: npt.ArrayLike, y: npt.ArrayLike, ellipse: SweepEllipse, phase_ref: float = 0.0
) -> FloatArray:
    """Sweep phase of positions, the inverse of :func:`xy_from_phase`.

    Parameters
    ----------
    x, y : array_like
        Positions, mm (same shape).
    ellipse : SweepEllipse
        Sweep geometry.
    phase_ref : float
        Phase reference, periods (subtracted).

    Returns
    -------
    ndarray
        Phases in [0, 1), shape of ``x``.

    Raises
    ------
    PhysicsValueError
        For ``x`` and ``y`` of different shapes or non-finite positions.

    Examples
    --------
    On an ellipse of amplitudes 10 and 5 mm about (1, -2) mm, the top point is a quarter
    period, and the point at 45 degrees of the sweep angle is 1/8 of a period (its polar
    angle about the centre, atan(5/10) = 0.074 periods, is not):

    >>> import numpy as np
    >>> ellipse = SweepEllipse(x0=1.0, y0=-2.0, ax=10.0, ay=5.0, delta=0.0)
    >>> phase_from_xy([1.0, 1.0 + 10 / np.sqrt(2)], [3.0, -2.0 + 5 / np.sqrt(2)], ellipse)
    array([0.25 , 0.125])

    It inverts :func:`xy_from_phase`, also with a phase error and a phase reference:

    >>> tilted = SweepEllipse(x0=0.0, y0=0.0, ax=10.0, ay=8.0, delta=0.3)
    >>> x, y = xy_from_phase([0.1, 0.6], tilted, phase_ref=0.2)
    >>> phase_from_xy(x, y, tilted, phase_ref=0.2)
    array([0.1, 0.6])
    """
    xs, ys = _coordinates(x, y)
    u = (xs - ellipse.x0) / ellipse.ax
    v = (ys - ellipse.y0) / ellipse.ay
    psi = np.arctan2((v - u * math.sin(ellipse.delta)) / math.cos(ellipse.delta), u)
    return wrap(psi / (2.0 * np.pi) - phase_ref)


def _algebraic_fit(x: FloatArray, y: FloatArray) -> SweepEllipse:
    """Direct least-squares ellipse (Halir & Flusser 1998), as a counter-clockwise sweep."""
    cx, cy = float(np.mean(x)), float(np.mean(y))
    scale = float(np.sqrt(np.mean((x - cx) ** 2 + (y - cy) ** 2)))
    if scale == 0.0:
        msg = "all points coincide: no ellipse can be fitted"
        raise CircleFitError(msg)
    xs, ys = (x - cx) / scale, (y - cy) / scale
    quadratic = np.column_stack([xs * xs, xs * ys, ys * ys])
    linear = np.column_stack([xs, ys, np.ones_like(xs)])
    s1, s2, s3 = quadratic.T @ quadratic, quadratic.T @ linear, linear.T @ linear
    try:
        transfer = -np.linalg.solve(s3, s2.T)
    except np.linalg.LinAlgError:
        msg = "the points are degenerate (collinear?): no ellipse can be fitted"
        raise CircleFitError(msg) from None
    reduced = s1 + s2 @ transfer
    reduced = np.array([reduced[2] / 2.0, -reduced[1], reduced[0] / 2.0])
    _, vectors = np.linalg.eig(reduced)
    vectors = np.real(vectors)
    condition = 4.0 * vectors[0] * vectors[2] - vectors[1] ** 2
    if not np.any(condition > 0.0):
        msg = "the points do not lie on an ellipse (the conic fit is a hyperbola or parabola)"
        raise CircleFitError(msg)
    a1 = vectors[:, int(np.argmax(condition))]
    a, b, c = a1
    d, e, f = transfer @ a1
    centre = np.linalg.solve(np.array([[2.0 * a, b], [b, 2.0 * c]]), np.array([-d, -e]))
    value = a * centre[0] ** 2 + b * centre[0] * centre[1] + c * centre[1] ** 2
    value += d * centre[0] + e * centre[1] + f
    coef_a, coef_b, coef_c = a / -value, b / -value, c / -value
    if not (coef_a > 0.0 and coef_c > 0.0):
        msg = "the conic fit is an imaginary ellipse: the points do not outline an ellipse"
        raise CircleFitError(msg)
    sin_delta = -coef_b / (2.0 * math.sqrt(coef_a * coef_c))
    cos2 = 1.0 - sin_delta**2
    return SweepEllipse(
        x0=cx + scale * float(centre[0]),
        y0=cy + scale * float(centre[1]),
        ax=scale / math.sqrt(coef_a * cos2),
        ay=scale / math.sqrt(coef_c * cos2),
        delta=math.asin(sin_delta),
    )


def _foot_points(params: FloatArray, x: FloatArray, y: FloatArray) -> FloatArray:
    """Sweep angles of the nearest points of the ellipse (Newton from the affine estimate)."""
    x0, y0, ax, ay, delta = params
    u = (x - x0) / ax
    v = (y - y0) / ay
    psi = np.arctan2((v - u * np.sin(delta)) / np.cos(delta), u)
    for _ in range(8):
        c, s = np.cos(psi), np.sin(psi)
        cd, sd = np.cos(psi + delta), np.sin(psi + delta)
        dx, dy = x - x0 - ax * c, y - y0 - ay * sd
        tx, ty = -ax * s, ay * cd
        gradient = dx * tx + dy * ty
        curvature = -(tx * tx + ty * ty) - dx * ax * c - dy * ay * sd
        psi = psi - gradient / np.where(curvature < 0.0, curvature, -(tx * tx + ty * ty))
    result: FloatArray = psi
    return result


def _distances(params: FloatArray, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Signed orthogonal distances and their Jacobian with respect to the parameters."""
    x0, y0, ax, ay, delta = params
    psi = _foot_points(params, x, y)
    c, s = np.cos(psi), np.sin(psi)
    cd, sd = np.cos(psi + delta), np.sin(psi + delta)
    tx, ty = -ax * s, ay * cd
    norm = np.hypot(tx, ty)
    nx, ny = ty / norm, -tx / norm
    distance = (x - x0 - ax * c) * nx + (y - y0 - ay * sd) * ny
    jacobian = -np.column_stack([nx, ny, nx * c, ny * sd, ny * ay * cd])
    return distance, jacobian


def fit_ellipse_with_covariance(
    x: npt.ArrayLike, y: npt.ArrayLike, *, clockwise: bool = False
) -> EllipseFit:
    """Fit the scanning ellipse to hit positions, with the covariance of its parameters.

    Parameters
    ----------
    x, y : array_like
        Hit positions, mm (same shape, at least 6 points around the ellipse).
    clockwise : bool
        The sweep runs clockwise (positions cannot tell; the conic is the same).

    Returns
    -------
    EllipseFit
        Geometry, covariance of (x0, y0, ax, ay, delta), RMS residual and point count.

    Raises
    ------
    CircleFitError
        For fewer than 6 points or points that do not outline an ellipse.
    """
    xs, ys = _coordinates(x, y)
    xs, ys = xs.reshape(-1), ys.reshape(-1)
    if xs.size < 6:
        msg = f"{xs.size} points given; an ellipse fit with errors needs at least 6"
        raise CircleFitError(msg)
    start = _algebraic_fit(xs, ys)
    initial = np.array([start.x0, start.y0, start.ax, start.ay, start.delta])
    big = np.inf
    result = least_squares(
        lambda p: _distances(p, xs, ys)[0],
        initial,
        jac=lambda p: _distances(p, xs, ys)[1],
        bounds=([-big, -big, 0.0, 0.0, -0.5 * np.pi], [big, big, big, big, 0.5 * np.pi]),
        x_scale="jac",
    )
    if not result.success:
        msg = f"the geometric ellipse fit did not converge: {result.message}"
        raise CircleFitError(msg)
    params = result.x
    residual, jacobian = _distances(params, xs, ys)
    variance = float(np.sum(residual**2)) / (xs.size - 5)
    try:
        covariance = np.asarray(variance * np.linalg.inv(jacobian.T @ jacobian), dtype=np.float64)
    except np.linalg.LinAlgError:
        msg = "the ellipse parameters are not determined by the points (singular Jacobian)"
        raise CircleFitError(msg) from None
    delta = float(params[4])
    if clockwise:
        flip = np.diag([1.0, 1.0, 1.0, 1.0, -1.0])
        covariance = np.asarray(flip @ covariance @ flip, dtype=np.float64)
        delta = math.remainder(math.pi - delta, 2.0 * math.pi)
    ellipse = SweepEllipse(
        float(params[0]), float(params[1]), float(params[2]), float(params[3]), delta
    )
    return EllipseFit(
        ellipse=ellipse,
        covariance=covariance,
        residual_rms=math.sqrt(float(np.mean(residual**2))),
        n_points=int(xs.size),
    )


def fit_ellipse(x: npt.ArrayLike, y: npt.ArrayLike, *, clockwise: bool = False) -> SweepEllipse:
    """Fit the scanning ellipse to hit positions (see :func:`fit_ellipse_with_covariance`).

    Parameters
    ----------
    x, y : array_like
        Hit positions, mm.
    clockwise : bool
        The sweep runs clockwise.

    Returns
    -------
    SweepEllipse

    Raises
    ------
    CircleFitError
        For fewer than 6 points or points that do not outline an ellipse.

    Examples
    --------
    Twelve points of a sweep give its geometry back:

    >>> import numpy as np
    >>> sweep = SweepEllipse(x0=1.0, y0=-2.0, ax=10.0, ay=8.0, delta=0.2)
    >>> x, y = xy_from_phase(np.linspace(0.0, 1.0, 12, endpoint=False), sweep)
    >>> fit = fit_ellipse(x, y)
    >>> [round(value, 6) for value in (fit.x0, fit.y0, fit.ax, fit.ay, fit.delta)]
    [1.0, -2.0, 10.0, 8.0, 0.2]
    """
    return fit_ellipse_with_covariance(x, y, clockwise=clockwise).ellipse


def phase_reference(
    phases_of_reference_peak: npt.ArrayLike, expected_phase: float, current_ref: float = 0.0
) -> float:
    """Phase reference that puts a known peak at its expected phase.

    Parameters
    ----------
    phases_of_reference_peak : array_like
        Phases in [0, 1) of hits of the reference peak, computed with ``current_ref``.
    expected_phase : float
        Where that peak belongs, periods (e.g. from the known flight time of the reference
        particle, :math:`t/T_0` modulo 1).
    current_ref : float
        The phase reference the phases were computed with.

    Returns
    -------
    float
        New ``phase_ref`` in [0, 1) for :func:`phase_from_xy`: with it the circular mean of the
        peak is ``expected_phase``.
    """
    mean = circular_mean(phases_of_reference_peak)
    return float(wrap(current_ref + mean - expected_phase))


@dataclass(frozen=True)
class PhaseDrift:
    """Slow drift of the phase of a reference peak over a run.

    Attributes
    ----------
    times : ndarray, shape (n_blocks,)
        Mean hit time of each block, ns.
    drift : ndarray, shape (n_blocks,)
        Circular mean of the peak minus the expected phase, periods, unwrapped from block to
        block (continuous, not folded into [0, 1)).
    error : ndarray, shape (n_blocks,)
        Standard error of each block mean, periods.
    counts : ndarray of int64, shape (n_blocks,)
        Hits per block.
    """

    times: FloatArray
    drift: FloatArray
    error: FloatArray
    counts: IntArray


def track_phase_drift(
    times: npt.ArrayLike,
    phases: npt.ArrayLike,
    block: float,
    expected_phase: float | None = None,
    min_count: int = 10,
) -> PhaseDrift:
    """Track the phase of reference-particle hits in time blocks.

    Parameters
    ----------
    times : array_like, shape (n,)
        Hit times (e.g. event timestamps), ns.
    phases : array_like, shape (n,)
        Phases in [0, 1) of the reference-peak hits.
    block : float
        Block length, ns (> 0); choose it so that a block holds enough hits for the wanted
        precision (standard error ~ peak width / sqrt(count)).
    expected_phase : float or None
        Nominal phase of the peak; None measures the drift from the first block.
    min_count : int
        Blocks with fewer hits are skipped (>= 2).

    Returns
    -------
    PhaseDrift

    Raises
    ------
    PhysicsValueError
        For mismatched inputs, a non-positive block, or no block with ``min_count`` hits.
    """
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    phi = np.asarray(phases, dtype=np.float64).reshape(-1)
    if t.shape != phi.shape or not np.all(np.isfinite(t)):
        msg = f"times {t.shape} and phases {phi.shape} must be finite arrays of one length"
        raise PhysicsValueError(msg)
    if not (math.isfinite(block) and block > 0.0):
        msg = f"block={block!r} ns must be finite and > 0"
        raise PhysicsValueError(msg)
    if min_count < 2:
        msg = f"min_count={min_count!r} must be >= 2"
        raise PhysicsValueError(msg)
    index = np.floor((t - (t.min() if t.size else 0.0)) / block).astype(np.int64)
    centres, means, errors, counts = [], [], [], []
    for k in np.unique(index):
        members = index == k
        count = int(np.count_nonzero(members))
        if count < min_count:
            continue
        centres.append(float(np.mean(t[members])))
        means.append(circular_mean(phi[members]))
        errors.append(circular_spread(phi[members]) / math.sqrt(count))
        counts.append(count)
    if not means:
        msg = f"no block of {block!r} ns holds min_count={min_count} reference hits"
        raise PhysicsValueError(msg)
    reference = means[0] if expected_phase is None else expected_phase
    drift = np.unwrap(2.0 * np.pi * (np.array(means) - reference)) / (2.0 * np.pi)
    drift = drift - np.round(drift[0])  # first block within half a period of zero
    return PhaseDrift(
        times=np.array(centres),
        drift=drift,
        error=np.array(errors),
        counts=np.array(counts, dtype=np.int64),
    )


def correct_drift(times: npt.ArrayLike, phases: npt.ArrayLike, drift: PhaseDrift) -> FloatArray:
    """Subtract the tracked drift (linearly interpolated in time, flat outside) from phases.

    Parameters
    ----------
    times : array_like, shape (n,)
        Hit times, ns.
    phases : array_like, shape (n,)
        Phases in [0, 1).
    drift : PhaseDrift
        From :func:`track_phase_drift`.

    Returns
    -------
    ndarray
        Corrected phases in [0, 1).
    """
    t = np.asarray(times, dtype=np.float64)
    phi = np.asarray(phases, dtype=np.float64)
    if t.shape != phi.shape:
        msg = f"times {t.shape} and phases {phi.shape} must have the same shape"
        raise PhysicsValueError(msg)
    return wrap(phi - np.interp(t, drift.times, drift.drift))
