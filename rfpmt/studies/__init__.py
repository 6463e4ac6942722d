"""Studies: calibration Monte Carlo, readout rate limits, Cherenkov detector response, figures.

Each study simulates with the models below it and returns its numbers as arrays or frozen
dataclasses with a ``to_dict`` of unit-keyed values; the command line formats them. The
modules are imported by name (``from rfpmt.studies.calibration import pair_study``); the
package binds none, so that one study does not import the models of the others.

:mod:`~rfpmt.studies.calibration`
    The paper's SpekC calibration: :func:`~rfpmt.studies.calibration.pair_study`,
    :func:`~rfpmt.studies.calibration.triplet_study`,
    :func:`~rfpmt.studies.calibration.spekc_calibration`.
:mod:`~rfpmt.studies.rates`
    Efficiency, corruption and resolution of each readout against the input rate:
    :func:`~rfpmt.studies.rates.rate_study`.
:mod:`~rfpmt.studies.cherenkov`
    Time response of a Cherenkov radiator read out by the RFPMT:
    :func:`~rfpmt.studies.cherenkov.study_species`.
:mod:`~rfpmt.studies.figures`
    Their figures (matplotlib, without pyplot).
"""

__all__ = ["calibration", "cherenkov", "figures", "rates"]
