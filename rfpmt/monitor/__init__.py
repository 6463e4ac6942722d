"""The live run monitor: a run's files followed as they appear, and the page that shows them.

:class:`~rfpmt.monitor.model.RunModel` is the state (file watching, histograms filled
incrementally), testable without a browser; :mod:`rfpmt.monitor.server` serves it.
"""

from rfpmt.monitor.errors import MonitorError
from rfpmt.monitor.model import RunModel, SpeciesPhases

__all__ = ["MonitorError", "RunModel", "SpeciesPhases"]
