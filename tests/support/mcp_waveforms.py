"""Test-only waveform run files of synthetic MCP pulses, for the tests of ``rfpmt process``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hepunits import ns

from rfpmt.dsp import synthetic
from rfpmt.io.waveform_files import write_waveform_file


def write_mcp_run(path: Path, seed: int, n: int = 80) -> None:
    """``n`` MCP pulses (amplitude 200, noise 2 ADC, baseline 2048) at 60-80 ns in records of
    512 samples of 0.2 ns, as a waveform run file at ``path``."""
    rng = np.random.default_rng(seed)
    x = synthetic.waveforms(
        synthetic.mcp_template(),
        512,
        0.2 * ns,
        60 * ns + rng.uniform(0, 20 * ns, n),
        200.0,
        noise=2.0,
        baseline=2048,
        rng=rng,
    )
    write_waveform_file(path, synthetic.quantise(x), 0.2 * ns)
