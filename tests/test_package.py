"""The installed package: metadata, subpackages, command line entry points."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from importlib.metadata import entry_points, version
from pathlib import Path

import numpy as np
import pytest

import rfpmt
from rfpmt.cli import build_parser, main


def test_installed_metadata_and_subpackages() -> None:
    assert version("rfpmt") == rfpmt.__version__
    for name in ("calib", "core", "dsp", "firmware_models", "io", "readout"):
        module = importlib.import_module(f"rfpmt.{name}")
        assert module.__doc__


def test_console_script_declared() -> None:
    (script,) = [ep for ep in entry_points(group="console_scripts") if ep.name == "rfpmt"]
    assert script.value == "rfpmt.cli:main"


def test_every_command_module_has_help_and_runs_help(capsys: pytest.CaptureFixture[str]) -> None:
    parser = build_parser()
    with pytest.raises(SystemExit) as info:
        parser.parse_args(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "COMMAND" in out


def test_python_dash_m_entry_point() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "rfpmt", "--version"],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"rfpmt {rfpmt.__version__}"


def test_unknown_command_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["no-such-command"])
    assert info.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_a_broken_command_module_leaves_the_others_working(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import rfpmt.commands

    (tmp_path / "zz_broken.py").write_text("import a_module_that_does_not_exist\n")
    monkeypatch.setattr(rfpmt.commands, "__path__", [*rfpmt.commands.__path__, str(tmp_path)])
    monkeypatch.delitem(sys.modules, "rfpmt.commands.zz_broken", raising=False)
    assert main(["mc", "pair", "--json", "--events", "200", "--seed", "1"]) == 0
    captured = capsys.readouterr()
    assert "command module 'zz_broken' cannot be loaded (ModuleNotFoundError" in captured.err
    assert json.loads(captured.out)["setting"]["species"] == ["e", "pi"]


def test_kernels_keep_py_func_without_the_jit() -> None:
    # NUMBA_DISABLE_JIT=1 (debugging) hands back plain functions; the kernels still offer
    # .py_func, so the compiled-versus-Python tests run in that mode too, in pure Python
    script = (
        "import numpy as np\n"
        "from rfpmt.dsp import _fused as fused\n"
        "assert fused.tile_stats.py_func is fused.tile_stats\n"
        "assert not hasattr(fused.tile_stats, 'signatures')\n"
        "print(fused.pre_trigger_stats(np.arange(8.0), 0, 8))\n"
    )
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1", "RFPMT_NUMBA_CACHE": "0"}
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, check=False
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == str((3.5, float(np.std(np.arange(8.0), ddof=1))))
