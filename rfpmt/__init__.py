"""rfpmt: RF photomultiplier readout and time-of-flight momentum calibration.

Subpackages
-----------
rfpmt.calib
    Kinematics, TOF solvers, RF cycles and phases, Monte Carlo, run planning.
rfpmt.readout
    Forward models of the detector (radiator to digitizer) and position reconstruction.
rfpmt.dsp
    Numba kernels turning digitized waveforms into pulses.
rfpmt.firmware_models
    Bit-accurate models of readout logic, packet formats and CAN slow-control nodes.

Units are those of :mod:`hepunits` throughout: MeV, mm, ns.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("rfpmt")
except PackageNotFoundError:  # pragma: no cover - running from an uninstalled tree
    __version__ = "0+unknown"

__all__ = ["__version__"]
