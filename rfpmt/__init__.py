"""rfpmt: RF photomultiplier readout and time-of-flight momentum calibration.

Rooms (subpackages) by layer, 0 to 5; a room imports only its own layer or those below it
-----------------------------------------------------------------------------------------
rfpmt.core
    0 ground: errors, units, validation, numba settings, machine resources, typing aliases.
rfpmt.calib
    1 base: kinematics, TOF solvers, RF cycles and phases, estimators, Monte Carlo, planning.
rfpmt.readout
    2 middle: forward models of the detector (radiator to digitizer), position reconstruction.
rfpmt.dsp
    2 middle: the DSP chain that turns digitized waveforms into pulses (numba kernels).
rfpmt.firmware_models
    2 middle: bit-accurate models of readout logic, the Timepix3 packet codec.
rfpmt.io
    3 I/O: HDF5 tables with units, atomic writes, waveform run files, raw Timepix3 files.
rfpmt.chain
    4 top: a simulated calibration run end to end, and the DSP on files and its scale-out.
rfpmt.studies
    4 top: Cherenkov light and timing, readout rate limits, calibration Monte Carlo.
rfpmt.slow_control
    4 top: slow control over CAN: bus and broker, device models, master, limits, recording.
rfpmt.commands
    5 commands: one module per subcommand of the ``rfpmt`` command line (:mod:`rfpmt.cli`).

The package itself binds only ``__version__``. Units are those of :mod:`hepunits`
throughout: MeV, mm, ns.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("rfpmt")
except PackageNotFoundError:  # pragma: no cover - running from an uninstalled tree
    __version__ = "0+unknown"

__all__ = ["__version__"]
