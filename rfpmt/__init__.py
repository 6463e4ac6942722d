"""rfpmt: RF photomultiplier readout and time-of-flight momentum calibration.

Subpackages, in layers (a room imports only its own layer or those below it)
--------------------------------------------------------------------------
rfpmt.core
    Ground: errors, units, validation, numba settings, machine resources, typing aliases.
rfpmt.calib
    Kinematics, TOF solvers, RF cycles and phases, Monte Carlo, run planning.
rfpmt.readout
    Forward models of the detector (radiator to digitizer) and position reconstruction.
rfpmt.dsp
    Numba kernels turning digitized waveforms into pulses.
rfpmt.firmware_models
    Bit-accurate models of readout logic and raw data formats.
rfpmt.io
    HDF5 helpers, waveform run files, raw Timepix3 files.
rfpmt.chain, rfpmt.studies, rfpmt.slow_control
    The simulation and reconstruction chain; calibration, rate and Cherenkov studies; slow
    control over CAN.
rfpmt.commands, rfpmt.cli
    The ``rfpmt`` command line.

The package itself binds only ``__version__``. Units are those of :mod:`hepunits`
throughout: MeV, mm, ns.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("rfpmt")
except PackageNotFoundError:  # pragma: no cover - running from an uninstalled tree
    __version__ = "0+unknown"

__all__ = ["__version__"]
