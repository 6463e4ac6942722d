"""Bit-accurate models of the readout logic and of the raw data formats.

Above :mod:`rfpmt.calib` and :mod:`rfpmt.dsp`, beside :mod:`rfpmt.readout`. Its modules are
imported by name (``from rfpmt.firmware_models import tpx3``); the package binds none, so that
importing one model compiles no other model's kernels.

:mod:`~rfpmt.firmware_models.fixed_point`
    Fixed-point words, rounding and overflow: :class:`~rfpmt.firmware_models.fixed_point.FixedFormat`.
:mod:`~rfpmt.firmware_models.trigger`
    The constant-fraction trigger in fixed point:
    :class:`~rfpmt.firmware_models.trigger.TriggerConfig`,
    :class:`~rfpmt.firmware_models.trigger.TriggerStream`.
:mod:`~rfpmt.firmware_models.cfd_word_width`
    The narrowest word width of the trigger that keeps its timing.
:mod:`~rfpmt.firmware_models.synthetic_pulses`
    Pulse trains for the trigger models.
:mod:`~rfpmt.firmware_models.tdc`
    A tapped-delay-line TDC and its code-density calibration.
:mod:`~rfpmt.firmware_models.coarse_timing`
    Coarse time stamps of the bunch clock and the species they identify.
:mod:`~rfpmt.firmware_models.event_builder`
    The event builder with its FIFO, dead time and back-pressure.
:mod:`~rfpmt.firmware_models.tpx3`
    Timepix3 raw packets: decoding (:func:`~rfpmt.firmware_models.tpx3.decode_file`,
    :func:`~rfpmt.firmware_models.tpx3.decode_bytes`) and encoding.
:mod:`~rfpmt.firmware_models.errors`
    Exceptions and warnings.
"""

__all__ = [
    "cfd_word_width",
    "coarse_timing",
    "errors",
    "event_builder",
    "fixed_point",
    "synthetic_pulses",
    "tdc",
    "tpx3",
    "trigger",
]
