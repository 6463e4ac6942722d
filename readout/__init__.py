"""Forward models of the RFPMT detector, radiator to digitizer, and position reconstruction.

The detector layer above :mod:`rfpmt.calib`. Its modules are imported by name
(``from rfpmt.readout import deflector, resistive_anode``); the package binds none, so that
importing one model (or :mod:`~rfpmt.readout.errors`) compiles no other model's kernels.

:mod:`~rfpmt.readout.radiator`
    Cherenkov slab radiator: threshold, angle, yield, photon arrival times.
:mod:`~rfpmt.readout.phototube`
    Photocathode, accelerating gap and transit-time spread:
    :class:`~rfpmt.readout.phototube.Phototube`, :func:`~rfpmt.readout.phototube.detect`.
:mod:`~rfpmt.readout.deflector`
    The RF deflector that maps a time to a position on a circle:
    :class:`~rfpmt.readout.deflector.Deflector`, :func:`~rfpmt.readout.deflector.deflect`.
:mod:`~rfpmt.readout.mcp`
    Chevron MCP gain, its rate sag and the single-electron pulse:
    :class:`~rfpmt.readout.mcp.MCPChevron`.
:mod:`~rfpmt.readout.resistive_anode`
    Resistive ring anode: charge division and its inversion,
    :class:`~rfpmt.readout.resistive_anode.ResistiveRing`,
    :func:`~rfpmt.readout.resistive_anode.reconstruct`.
:mod:`~rfpmt.readout.delay_line`
    Delay-line ring anode: :class:`~rfpmt.readout.delay_line.DelayLineRing`,
    :func:`~rfpmt.readout.delay_line.reconstruct_angle`.
:mod:`~rfpmt.readout.charge_window`
    Bias of a finite charge-integration window on the resistive-anode fraction.
:mod:`~rfpmt.readout.pixel_asic`, :mod:`~rfpmt.readout.pixel_clustering`
    A Timepix3-like pixel anode: hits and TDC words, clusters and absolute times.
:mod:`~rfpmt.readout.frontend`
    Shaper, noise, RF pick-up and digitizer: :class:`~rfpmt.readout.frontend.Shaper`,
    :class:`~rfpmt.readout.frontend.Digitizer`.
:mod:`~rfpmt.readout.waveform_sim`
    Digitized anode waveforms of a hit train.
:mod:`~rfpmt.readout.deadtime`, :mod:`~rfpmt.readout.rate_models`
    Dead time and pile-up, analytic and event by event, per readout.
:mod:`~rfpmt.readout.errors`
    Exceptions and warnings.

Units are those of :mod:`hepunits`: mm, ns, MeV.
"""

__all__ = [
    "charge_window",
    "deadtime",
    "deflector",
    "delay_line",
    "errors",
    "frontend",
    "mcp",
    "phototube",
    "pixel_asic",
    "pixel_clustering",
    "radiator",
    "rate_models",
    "resistive_anode",
    "waveform_sim",
]
