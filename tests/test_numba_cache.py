"""The numba cache folder of the package: keyed by a digest of all its sources."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rfpmt.core import numba_config


def _tree(root: Path) -> None:
    (root / "sub").mkdir(parents=True)
    (root / "__pycache__").mkdir()
    (root / "a.py").write_text("x = 1\n")
    (root / "sub" / "b.py").write_text("y = 2\n")


def test_digest_follows_every_source_and_nothing_else(tmp_path: Path) -> None:
    _tree(tmp_path)
    first = numba_config.source_digest(tmp_path, rooms=None)
    assert len(first) == 16
    assert numba_config.source_digest(tmp_path, rooms=None) == first
    (tmp_path / "__pycache__" / "c.py").write_text("ignored\n")
    (tmp_path / "notes.txt").write_text("not a source\n")
    assert numba_config.source_digest(tmp_path, rooms=None) == first
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")  # a callee in another module changed
    changed = numba_config.source_digest(tmp_path, rooms=None)
    assert changed != first
    (tmp_path / "sub" / "b.py").rename(tmp_path / "b.py")  # same content, other place
    assert numba_config.source_digest(tmp_path, rooms=None) not in {first, changed}


def test_digest_covers_the_kernel_rooms_only(tmp_path: Path) -> None:
    for room in ("dsp", "chain"):
        (tmp_path / room).mkdir()
        (tmp_path / room / "m.py").write_text("x = 1\n")
    first = numba_config.source_digest(tmp_path)
    (tmp_path / "chain" / "m.py").write_text("x = 2\n")  # above the kernels: same cache
    assert numba_config.source_digest(tmp_path) == first
    (tmp_path / "dsp" / "m.py").write_text("x = 2\n")
    assert numba_config.source_digest(tmp_path) != first


def test_package_digest_covers_the_package_rooms() -> None:
    import rfpmt

    assert Path(rfpmt.__file__).resolve().parent == numba_config.PACKAGE
    assert all((numba_config.PACKAGE / room).is_dir() for room in numba_config.KERNEL_ROOMS)


def test_cache_folder_prunes_only_long_unused_siblings(tmp_path: Path) -> None:
    old = tmp_path / "rfpmt-0000000000000000"
    recent = tmp_path / "rfpmt-1111111111111111"
    other = tmp_path / "someone-else"
    for folder in (old, recent, other):
        folder.mkdir()
    stale = time.time() - (numba_config.CACHE_KEEP_DAYS + 1) * 86400.0
    os.utime(old, (stale, stale))
    os.utime(other, (stale, stale))
    folder = numba_config.cache_folder(tmp_path)
    assert folder == tmp_path / f"rfpmt-{numba_config.source_digest()}"
    assert not old.exists()
    assert recent.is_dir()
    assert other.is_dir()  # not ours


def test_kernels_cache_in_the_digest_folder_only(tmp_path: Path) -> None:
    script = (
        "import numpy as np, numba\n"
        "from rfpmt.dsp import _fused as fused\n"
        "fused.pre_trigger_stats(np.arange(8.0), 0, 8)\n"
        "print(numba.config.CACHE_DIR)\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "RFPMT_NUMBA_CACHE": "1"}
    env.pop("NUMBA_DISABLE_JIT", None)
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, check=True
    )
    assert result.stdout.strip() == str(tmp_path)  # numba's own setting is left as it was
    cached = [path.relative_to(tmp_path) for path in tmp_path.rglob("*.nbi")]
    assert cached
    digest = f"rfpmt-{numba_config.source_digest()}"
    assert all(path.parts[0] == digest for path in cached)
    assert any("pre_trigger_stats" in path.name for path in cached)


def test_no_home_folder_falls_back_to_numbas_own_places(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_home() -> Path:
        msg = "Could not determine home directory."
        raise RuntimeError(msg)

    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setattr(Path, "home", staticmethod(no_home))
    assert numba_config._package_folder() == ""
    monkeypatch.setenv("NUMBA_CACHE_DIR", "/somewhere")  # given: no home needed
    assert numba_config._package_folder().startswith("/somewhere/rfpmt-")


@pytest.mark.parametrize(
    ("features", "has", "strip"), [("+avx2,+fma", False, 8), ("+avx2,+fma,+avx512f", True, 16)]
)
def test_vector_width_follows_the_features_numba_compiles_for(
    features: str, has: bool, strip: int
) -> None:
    code = (
        "from rfpmt.core.numba_config import target_has\n"
        "from rfpmt.dsp._first_order import STRIP\n"
        "print(target_has('avx512f'), target_has('avx512'), STRIP)"
    )
    env = {**os.environ, "NUMBA_CPU_FEATURES": features}
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert result.stdout.split() == [str(has), "False", str(strip)]  # whole names only
