"""The configuration of the small simulated run that tests share (``small_chain``)."""

from rfpmt.chain.config import RunConfig

SMALL = RunConfig(particles=150, flat_field=1200)
"""150 particles per species, a 1200-particle uniform run: seconds, not minutes."""
