"""Real subprocesses: SIGTERM and Ctrl-C mid-write, a full disk, a pipe closed early.

Each leaves nothing behind (no output, no ``.part``), ends with the status a shell expects
and says so in one line, without a traceback.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import FrameType

import pytest

ENV = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}

AS_IN_A_TERMINAL = (
    "import runpy, signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "runpy.run_module('rfpmt', run_name='__main__')"
)
"""``python -m rfpmt`` with Ctrl-C's default handler: a test run started in the background of
a shell without job control (``pytest &`` in a script) ignores SIGINT, and so would its
children (Python keeps an ignored SIGINT ignored), which would run to their end."""


def _rfpmt(*argv: str, cwd: Path, **options: object) -> subprocess.Popen[str]:
    process: subprocess.Popen[str] = subprocess.Popen(
        [sys.executable, "-c", AS_IN_A_TERMINAL, *argv],
        cwd=cwd,
        env=ENV,
        stderr=subprocess.PIPE,
        text=True,
        **options,  # type: ignore[call-overload]
    )
    return process


def _finished(argv: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    """Python with ``argv``, run to its end in ``cwd``."""
    return subprocess.run(
        [sys.executable, *argv],
        cwd=cwd,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


@pytest.mark.parametrize(
    ("number", "status", "word"),
    [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")],
)
def test_signal_mid_write_removes_the_temporary(
    tmp_path: Path, number: int, status: int, word: str
) -> None:
    process = _rfpmt(
        "sim",
        "waveforms",
        "--events",
        "200000",
        "-o",
        "big.h5",
        "--no-progress",
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # wait until the writer has written some blocks
        parts = list(tmp_path.glob(".big.h5.*.part"))
        if parts and parts[0].stat().st_size > 1 << 20:
            break
        assert process.poll() is None, process.communicate()[1]
        time.sleep(0.05)
    else:
        process.kill()
        pytest.fail("no temporary file grew within 120 s")
    process.send_signal(number)
    _, err = process.communicate(timeout=60)
    assert process.returncode == status, err
    assert err.strip().splitlines() == [f"rfpmt sim waveforms: {word}"]
    assert list(tmp_path.iterdir()) == []


def test_full_disk_is_one_message_and_no_file(tmp_path: Path) -> None:
    """A 2 MB file-size limit stands in for a full disk; the size check before the run is
    bypassed so that the write itself fails (HDF5 2.0 used to crash here, SIGSEGV)."""
    script = (
        "import resource, signal, sys\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (2 << 20, 2 << 20))\n"
        "import rfpmt.core.resources\n"
        "rfpmt.core.resources.free_space = lambda folder: 1 << 60\n"
        "from rfpmt.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    result = _finished(
        ["-c", script, "sim", "waveforms", "--events", "2000", "-o", "big.h5"], tmp_path
    )
    assert result.returncode == 1, result.stderr
    (line,) = result.stderr.splitlines()
    assert line.startswith("rfpmt: error: cannot write big.h5: File too large"), line
    assert list(tmp_path.iterdir()) == []


def test_size_check_refuses_what_cannot_fit(tmp_path: Path) -> None:
    result = _finished(
        ["-m", "rfpmt", "sim", "waveforms", "--events", "1e12", "-o", "x.h5"], tmp_path
    )
    assert result.returncode == 1
    (line,) = result.stderr.splitlines()
    assert re.fullmatch(
        r"rfpmt: error: sim waveforms --events 1000000000000 --samples 1024 needs 4.2\d PB of disk "
        r"in '.', "
        r"[\d.]+ [kMGTP]?B free: refused before starting",
        line,
    ), line
    assert list(tmp_path.iterdir()) == []


def test_closed_pipe_ends_quietly(tmp_path: Path) -> None:
    """``rfpmt mc pair --json | head``: the reader has gone before the JSON is written."""
    process = _rfpmt(
        "mc", "pair", "--json", "--events", "1000", cwd=tmp_path, stdout=subprocess.PIPE
    )
    assert process.stdout is not None
    process.stdout.close()
    _, err = process.communicate(timeout=120)
    assert process.returncode in (0, 141), err
    assert err == ""


def test_sigterm_mid_run_leaves_no_folder(tmp_path: Path) -> None:
    """``rfpmt run`` writes into a temporary folder: killed with files in it, nothing stays."""
    (tmp_path / "run.toml").write_text("")
    process = _rfpmt(
        "run", "run.toml", "--out", "out", "--no-progress", cwd=tmp_path, stdout=subprocess.DEVNULL
    )
    deadline = time.monotonic() + 300  # a fresh numba cache compiles first
    while not any(tmp_path.glob(".out.*.part/*.h5")):
        assert process.poll() is None, process.communicate()[1]
        if time.monotonic() > deadline:
            process.kill()
            pytest.fail("the run wrote no file within 300 s")
        time.sleep(0.1)
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=300)
    assert process.returncode == 143, err
    assert err.strip().splitlines() == ["rfpmt run: terminated"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.toml"]


def test_a_signal_at_the_first_instruction_of_a_write_waits_for_hdf5(tmp_path: Path) -> None:
    """SIGTERM's handler run at the entry of a file method that HDF5 calls (made to happen
    with a trace function): its exception is raised once HDF5 has returned, not into HDF5
    as a failed write, and the temporary is removed."""
    import numpy as np

    from rfpmt.cli import Terminated, _signals
    from rfpmt.io import hdf5

    write = hdf5._GuardedFile.write.__code__
    frames: list[FrameType] = []

    def at_a_write(frame: FrameType, event: str, _arg: object) -> None:
        if event == "call" and frame.f_code is write and not frames:
            frames.append(frame)
            handler = signal.getsignal(signal.SIGTERM)
            assert callable(handler)
            handler(signal.SIGTERM, frame)

    with (  # noqa: PT012 - the write and its flush
        _signals(),
        pytest.raises(Terminated),
        hdf5.create_output(tmp_path / "x.h5") as file,
    ):
        hdf5.create_table(file, "t", {"x": np.arange(100_000)}, {"x": ""})
        sys.settrace(at_a_write)
        try:
            file.flush()
        finally:
            sys.settrace(None)
        assert frames, "HDF5 wrote nothing on flush"
    assert list(tmp_path.iterdir()) == []


def test_a_signal_whose_exception_is_lost_still_commits_nothing(tmp_path: Path) -> None:
    """A SIGTERM whose exception something swallows (a handler run inside a destructor, whose
    exceptions Python only prints): no output is committed after it, and the command still
    ends as terminated; the caller's writes after the command are not affected."""
    from rfpmt.cli import Terminated, _raise_lost_signal, _signals
    from rfpmt.io import hdf5

    with _signals():
        handler = signal.getsignal(signal.SIGTERM)
        assert callable(handler)
        with pytest.raises(Terminated), hdf5.atomic_output(tmp_path / "x.h5") as temporary:  # noqa: PT012 - the write, then the lost signal
            temporary.write_bytes(b"half a run")
            with contextlib.suppress(Terminated):  # lost, as in a destructor
                handler(signal.SIGTERM, None)
        with pytest.raises(Terminated):
            _raise_lost_signal()
    assert list(tmp_path.iterdir()) == []
    with hdf5.atomic_output(tmp_path / "later.h5") as temporary:
        temporary.write_bytes(b"")
    assert [p.name for p in tmp_path.iterdir()] == ["later.h5"]


def test_a_signal_in_a_destructor_is_silent_and_stops_the_writer(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """SIGTERM's handler run inside a destructor (seen in CI: a weakref callback of the
    writer): Python cannot raise its exception there, prints nothing for it, and the writer
    stops at its next block with nothing left."""
    from rfpmt.cli import Terminated, _signals
    from rfpmt.io import hdf5

    blocks_after: list[int] = []
    with _signals():
        handler = signal.getsignal(signal.SIGTERM)
        assert callable(handler)

        class _Collected:
            def __del__(self) -> None:
                handler(signal.SIGTERM, None)

        with pytest.raises(Terminated), hdf5.create_output(tmp_path / "x.h5") as file:  # noqa: PT012 - a block, the signal, the next block's check
            file["block"] = [1, 2, 3]
            _Collected()  # destroyed at once: the handler's exception is lost
            hdf5.check_written(file)
            blocks_after.append(1)
    assert blocks_after == []
    assert list(tmp_path.iterdir()) == []
    assert capsys.readouterr().err == ""
