"""Time-of-flight calibration: kinematics, solvers, RF cycles, Monte Carlo and planning.

The base layer above :mod:`rfpmt.core`: what it needs of the detector (a species' delay in the
radiator) it takes as an argument (:data:`~rfpmt.calib.estimators.SpeciesDelay`). Its modules
are imported by name (``from rfpmt.calib import particles, tof``); the package binds none, so
that the mass table loads without numba and scipy.

:mod:`~rfpmt.calib.particles`
    Species masses: :func:`~rfpmt.calib.particles.mass`.
:mod:`~rfpmt.calib.tof`
    Flight time and its closed-form inversions: :func:`~rfpmt.calib.tof.flight_time`,
    :func:`~rfpmt.calib.tof.solve_pair`, :func:`~rfpmt.calib.tof.solve_triplet`.
:mod:`~rfpmt.calib.cycles`
    RF phases and cycle numbers: :func:`~rfpmt.calib.cycles.circular_mean`,
    :func:`~rfpmt.calib.cycles.unwrap`, :func:`~rfpmt.calib.cycles.resolve_cycles`.
:mod:`~rfpmt.calib.circle`
    The scanning ellipse: :func:`~rfpmt.calib.circle.fit_ellipse`,
    :func:`~rfpmt.calib.circle.phase_from_xy`, drift tracking.
:mod:`~rfpmt.calib.estimators`
    Momentum and path from measured phases: :func:`~rfpmt.calib.estimators.estimate_pair`,
    :func:`~rfpmt.calib.estimators.estimate_triplet`.
:mod:`~rfpmt.calib.montecarlo`
    Simulated calibration runs: :func:`~rfpmt.calib.montecarlo.simulate_run`.
:mod:`~rfpmt.calib.planning`
    Error budget and run size: :func:`~rfpmt.calib.planning.error_budget`,
    :func:`~rfpmt.calib.planning.events_needed`.
:mod:`~rfpmt.calib.errors`
    Exceptions and warnings.
"""

__all__ = ["circle", "cycles", "errors", "estimators", "montecarlo", "particles", "planning", "tof"]
