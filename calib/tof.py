r"""Time of flight and its inversion: momentum and path from measured flight times.

A particle of mass :math:`m` and momentum :math:`p` crosses a path :math:`L` in

.. math:: t = \tau \sqrt{1 + m^2/p^2}, \qquad \tau = L/c .

Write :math:`s = \tau^2` and :math:`w = \tau^2/p^2`; then :math:`t_i^2 = s + m_i^2 w` is linear
in the unknowns, which gives every solver below in closed form.

Pair with known path (:func:`solve_pair`)
    With :math:`\Delta t = t_h - t_l` and :math:`r = m_l^2/(m_h^2 - m_l^2)`, eliminating
    :math:`w` gives :math:`t_l^2 - 2 r \Delta t\, t_l - r\Delta t^2 - \tau^2 = 0`, so

    .. math:: t_l = r\Delta t + \sqrt{\tau^2 + r(1+r)\Delta t^2},

    a sum of positive terms (no cancellation). The paper's printed Eq. 14 misplaces the
    factor 1/2 and the discriminant (its ``0.5[...] + sqrt(D)`` keeps a factor 2 in
    :math:`\sqrt D`); the line above is the corrected root. The momentum follows without the
    cancelling difference :math:`t_l^2 - \tau^2` of Eq. 6:

    .. math:: p = \tau \sqrt{\frac{m_h^2 - m_l^2}{\Delta t\,(t_l + t_h)}} .

Two absolute times (:func:`solve_times`, Eq. 5-6)
    :math:`\tau^2 = (t_l^2 m_h^2 - t_h^2 m_l^2)/(m_h^2 - m_l^2)` and :math:`p` as above.

Triplet with unknown path (:func:`solve_triplet`, Eq. 18 generalised)
    With :math:`d_i = t_i - t_{ref}` and :math:`M_i = m_i^2 - m_{ref}^2`,
    :math:`2 t_{ref} d_i + d_i^2 = M_i w` for i = 1, 2, hence

    .. math:: t_{ref} = \frac{d_2^2 M_1 - d_1^2 M_2}{2\,(d_1 M_2 - d_2 M_1)} ,

    then :math:`w = (2 t_{ref} d_1 + d_1^2)/M_1`, :math:`\tau^2 = t_{ref}^2 - m_{ref}^2 w`,
    :math:`p = \tau/\sqrt{w}`. When all three species are near :math:`\beta = 1` the
    denominator is a small difference of large terms and the result amplifies timing errors;
    :class:`~rfpmt.calib.errors.IllConditionedWarning` is issued then.

Units are hepunits: masses and momenta in MeV, lengths in mm, times in ns. All functions take
scalars or arrays and broadcast.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
from hepunits import c_light

from rfpmt.calib.errors import IllConditionedWarning, PhysicsValueError

ArrayLike = npt.ArrayLike
FloatArray = npt.NDArray[np.float64]

CONDITION_LIMIT: Final = 100.0
"""Relative condition number of a triplet solve above which a warning is issued.

It is the factor by which a relative error of the measured differences is amplified in the
reference flight time. For the SpekC e+/p/d triplet at 800 MeV/c it is 8.4 and for e/pi/K at
133 MeV/c 4.9; it reaches 230 for e/pi/K at 3 GeV/c and
grows without bound as all three species approach beta = 1."""


@dataclass(frozen=True)
class PairSolution:
    """Solution of a pair TOF difference.

    Attributes
    ----------
    p : float or ndarray
        Common momentum, MeV.
    t_light, t_heavy : float or ndarray
        Flight times of the light and heavy species, ns.
    """

    p: FloatArray | float
    t_light: FloatArray | float
    t_heavy: FloatArray | float


@dataclass(frozen=True)
class TimesSolution:
    """Path and momentum from two absolute flight times.

    Attributes
    ----------
    length : float or ndarray
        Flight path, mm.
    p : float or ndarray
        Common momentum, MeV.
    """

    length: FloatArray | float
    p: FloatArray | float


@dataclass(frozen=True)
class TripletSolution:
    """Solution of a triplet of TOF differences.

    Attributes
    ----------
    t_ref : float or ndarray
        Flight time of the reference species, ns.
    length : float or ndarray
        Flight path, mm.
    p : float or ndarray
        Common momentum, MeV.
    condition : float or ndarray
        Relative condition number of ``t_ref`` with respect to the two differences.
    """

    t_ref: FloatArray | float
    length: FloatArray | float
    p: FloatArray | float
    condition: FloatArray | float


def _out(value: FloatArray) -> FloatArray | float:
    """Return a 0-d result as a Python float, arrays unchanged."""
    return float(value) if value.ndim == 0 else value


def _as_float(value: ArrayLike, name: str) -> FloatArray:
    array = np.asarray(value, dtype=np.float64)
    bad = ~np.isfinite(array)
    if np.any(bad):
        first = array[bad].flat[0]
        msg = f"{name} must be finite; got {first!r}" + (
            f" at index {np.argwhere(bad)[0].tolist()}" if array.ndim else ""
        )
        raise PhysicsValueError(msg)
    return array


def _require(condition: npt.NDArray[np.bool_], name: str, value: FloatArray, rule: str) -> None:
    """Raise PhysicsValueError naming the argument, the first offending value and the rule."""
    if np.all(condition):
        return
    bad = ~np.broadcast_to(condition, value.shape) if value.ndim else ~condition
    first = np.broadcast_to(value, bad.shape)[bad].flat[0] if np.ndim(bad) else value
    where = f" (first at index {np.argwhere(bad)[0].tolist()})" if np.ndim(bad) else ""
    msg = f"{name}={float(first)!r} is not physical: {rule}{where}"
    raise PhysicsValueError(msg)


def _masses(m_light: float, m_heavy: float) -> tuple[float, float]:
    light = float(m_light)
    heavy = float(m_heavy)
    if not (np.isfinite(light) and light >= 0.0):
        msg = f"m_light={m_light!r} must be a finite mass >= 0 MeV"
        raise PhysicsValueError(msg)
    if not (np.isfinite(heavy) and heavy > light):
        msg = f"m_heavy={m_heavy!r} must be finite and larger than m_light={m_light!r} MeV"
        raise PhysicsValueError(msg)
    return light, heavy


def flight_time(mass: ArrayLike, p: ArrayLike, length: ArrayLike) -> FloatArray | float:
    """Flight time of a particle over a path.

    Parameters
    ----------
    mass : float or array_like
        Rest energy, MeV (>= 0).
    p : float or array_like
        Momentum, MeV (> 0).
    length : float or array_like
        Path length, mm (> 0).

    Returns
    -------
    float or ndarray
        ``length / c * sqrt(1 + mass**2 / p**2)`` in ns, broadcast over the inputs.

    Raises
    ------
    PhysicsValueError
        For non-finite input, negative mass, or non-positive momentum or length.
    """
    m = _as_float(mass, "mass")
    mom = _as_float(p, "p")
    path = _as_float(length, "length")
    _require(m >= 0.0, "mass", m, "mass must be >= 0 MeV")
    _require(mom > 0.0, "p", mom, "momentum must be > 0 MeV")
    _require(path > 0.0, "length", path, "path length must be > 0 mm")
    return _out(path / c_light * (np.hypot(mom, m) / mom))


def solve_pair(dt: ArrayLike, length: ArrayLike, m_light: float, m_heavy: float) -> PairSolution:
    """Momentum and flight times from the TOF difference of two species over a known path.

    Parameters
    ----------
    dt : float or array_like
        ``t_heavy - t_light``, ns (> 0).
    length : float or array_like
        Flight path, mm (> 0); broadcast against ``dt``.
    m_light, m_heavy : float
        Rest energies in MeV with ``m_heavy > m_light >= 0``.

    Returns
    -------
    PairSolution
        ``.p`` (MeV), ``.t_light`` and ``.t_heavy`` (ns).

    Raises
    ------
    PhysicsValueError
        For equal or misordered masses, ``dt <= 0``, ``length <= 0`` or non-finite input.
    """
    light, heavy = _masses(m_light, m_heavy)
    delta = _as_float(dt, "dt")
    path = _as_float(length, "length")
    _require(delta > 0.0, "dt", delta, "t_heavy - t_light must be > 0 ns")
    _require(path > 0.0, "length", path, "path length must be > 0 mm")
    tau = path / c_light
    mass_sq_diff = (heavy - light) * (heavy + light)
    ratio = light**2 / mass_sq_diff
    t_light = ratio * delta + np.sqrt(tau**2 + ratio * (1.0 + ratio) * delta**2)
    t_heavy = t_light + delta
    p = tau * np.sqrt(mass_sq_diff / (delta * (t_light + t_heavy)))
    return PairSolution(p=_out(p), t_light=_out(t_light), t_heavy=_out(t_heavy))


def solve_times(
    t_light: ArrayLike, t_heavy: ArrayLike, m_light: float, m_heavy: float
) -> TimesSolution:
    """Path and momentum from the absolute flight times of two species (paper Eq. 5-6).

    Parameters
    ----------
    t_light, t_heavy : float or array_like
        Flight times, ns, with ``t_light < t_heavy < t_light * m_heavy / m_light``.
    m_light, m_heavy : float
        Rest energies in MeV with ``m_heavy > m_light >= 0``.

    Returns
    -------
    TimesSolution
        ``.length`` (mm) and ``.p`` (MeV).

    Raises
    ------
    PhysicsValueError
        If the times admit no real solution, or for invalid masses or non-finite input.
    """
    light, heavy = _masses(m_light, m_heavy)
    tl = _as_float(t_light, "t_light")
    th = _as_float(t_heavy, "t_heavy")
    _require(tl > 0.0, "t_light", tl, "flight time must be > 0 ns")
    tl, th = np.broadcast_arrays(tl, th)
    _require(th > tl, "t_heavy", th, "the heavy species must arrive after the light one")
    mass_sq_diff = (heavy - light) * (heavy + light)
    tau_sq = ((tl * heavy) ** 2 - (th * light) ** 2) / mass_sq_diff
    _require(
        tau_sq > 0.0,
        "t_heavy",
        th,
        "t_heavy / t_light must be below m_heavy / m_light (else no real path)",
    )
    tau = np.sqrt(tau_sq)
    p = tau * np.sqrt(mass_sq_diff / ((th - tl) * (th + tl)))
    return TimesSolution(length=_out(tau * c_light), p=_out(p))


def solve_triplet(
    dt1: ArrayLike, dt2: ArrayLike, m_ref: float, m1: float, m2: float
) -> TripletSolution:
    """Path, momentum and reference flight time from a triplet of species (Eq. 18 generalised).

    Parameters
    ----------
    dt1, dt2 : float or array_like
        ``t_1 - t_ref`` and ``t_2 - t_ref``, ns; each has the sign of ``m_i - m_ref``.
    m_ref, m1, m2 : float
        Rest energies in MeV of the reference species and the two others; all distinct.

    Returns
    -------
    TripletSolution
        ``.t_ref`` (ns), ``.length`` (mm), ``.p`` (MeV) and ``.condition``.

    Raises
    ------
    PhysicsValueError
        For coincident masses, wrong signs of the differences, or differences that admit no
        real solution.

    Warns
    -----
    IllConditionedWarning
        If the relative condition number exceeds :data:`CONDITION_LIMIT` (all three species
        near beta = 1).
    """
    masses = [float(m_ref), float(m1), float(m2)]
    names = ["m_ref", "m1", "m2"]
    for name, value in zip(names, masses, strict=True):
        if not (np.isfinite(value) and value >= 0.0):
            msg = f"{name}={value!r} must be a finite mass >= 0 MeV"
            raise PhysicsValueError(msg)
    for i, j in ((0, 1), (0, 2), (1, 2)):
        if masses[i] == masses[j]:
            msg = f"{names[i]} and {names[j]} are equal ({masses[i]!r} MeV): masses must differ"
            raise PhysicsValueError(msg)
    ref = masses[0]
    big_m1 = (masses[1] - ref) * (masses[1] + ref)
    big_m2 = (masses[2] - ref) * (masses[2] + ref)
    d1 = _as_float(dt1, "dt1")
    d2 = _as_float(dt2, "dt2")
    d1, d2 = np.broadcast_arrays(d1, d2)
    _require(d1 * big_m1 > 0.0, "dt1", d1, "t_1 - t_ref must have the sign of m1 - m_ref")
    _require(d2 * big_m2 > 0.0, "dt2", d2, "t_2 - t_ref must have the sign of m2 - m_ref")
    numerator = d2**2 * big_m1 - d1**2 * big_m2
    denominator = 2.0 * (d1 * big_m2 - d2 * big_m1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ref = numerator / denominator
    _require(
        np.isfinite(t_ref) & (t_ref > 0.0),
        "dt2",
        d2,
        "the two differences admit no positive reference flight time",
    )
    w = (2.0 * t_ref * d1 + d1**2) / big_m1
    tau_sq = t_ref**2 - ref**2 * w
    _require(
        (w > 0.0) & (tau_sq > 0.0),
        "dt1",
        d1,
        "the two differences admit no real path and momentum",
    )
    tau = np.sqrt(tau_sq)
    # relative condition number of t_ref(d1, d2): d t_ref / d d_i = -+2 M_j (d_i + t_ref) / den
    grad1 = -2.0 * big_m2 * (d1 + t_ref) / denominator
    grad2 = 2.0 * big_m1 * (d2 + t_ref) / denominator
    condition = np.hypot(grad1 * d1, grad2 * d2) / t_ref
    n_bad = int(np.count_nonzero(condition > CONDITION_LIMIT))
    if n_bad:
        msg = (
            f"triplet solve is ill-conditioned for {n_bad} of {condition.size} input(s): "
            f"condition number up to {float(np.max(condition)):.3g} > {CONDITION_LIMIT:g}; "
            "timing errors are amplified that much (all species near beta = 1?)"
        )
        warnings.warn(msg, IllConditionedWarning, stacklevel=2)
    return TripletSolution(
        t_ref=_out(t_ref),
        length=_out(tau * c_light),
        p=_out(tau / np.sqrt(w)),
        condition=_out(condition),
    )
