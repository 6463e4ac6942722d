"""Exceptions and warnings of :mod:`rfpmt.calib`."""

from rfpmt.core.errors import RfpmtError, RfpmtWarning


class CalibError(RfpmtError):
    """Base class of calibration errors."""


class PhysicsValueError(CalibError, ValueError):
    """Input with no physical solution (wrong sign, equal masses, NaN, non-positive length)."""


class UnknownParticleError(CalibError, KeyError):
    """A particle name that is not in the mass table."""

    def __str__(self) -> str:  # KeyError quotes its message; show it plainly
        return str(self.args[0]) if self.args else ""


class IllConditionedWarning(RfpmtWarning):
    """A solve is numerically or statistically ill-conditioned (e.g. a triplet near beta = 1)."""


class CycleAmbiguityWarning(RfpmtWarning):
    """The RF cycle number cannot be resolved reliably from the coarse time given."""


class PlanningError(CalibError, ValueError):
    """A run plan that is ill-posed or impossible (bad spread, no target, unreachable target)."""


class CircleFitError(CalibError, ValueError):
    """A scanning-circle/ellipse fit failed: too few points, collinear or not an ellipse."""
