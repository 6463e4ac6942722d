"""The monitor's current estimate: the chain's stage solvers on the phases of a run's files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from hepunits import MeV
from small_run import SMALL

from rfpmt.chain.config import RunConfig, from_dict
from rfpmt.chain.photons import file_tag
from rfpmt.io.hdf5 import open_input, read_table
from rfpmt.monitor.estimate import current_estimates


def _phases(folder: Path, config: RunConfig) -> tuple[dict[str, dict[str, Any]], RunConfig]:
    """The valid phases of each species' positions file, by stage and species name."""
    phases: dict[str, dict[str, Any]] = {}
    stated = None
    for stage in ("triplet", "pair"):
        for species in config.stage(stage).species:
            tag = file_tag(stage, species)
            with open_input(folder / f"positions_{tag}.h5") as file:
                table = read_table(file, "positions")
                stated = from_dict(json.loads(file.attrs["config_json"]))
            phases.setdefault(stage, {})[species] = table["phase"][table["valid"].astype(bool)]
    assert stated is not None
    return phases, stated


def test_the_estimate_from_the_files_is_the_chains(
    small_chain: tuple[Path, dict[str, Any]],
) -> None:
    """The run's files, their own configuration: the path, momenta, time differences and RF
    cycles of summary.json (the same solver on the same phases: equal to rounding)."""
    folder, summary = small_chain
    phases, config = _phases(folder, SMALL)
    assert config == SMALL
    estimate = current_estimates(config, phases)
    triplet, pair = summary["chain_triplet"], summary["chain_pair"]
    assert estimate["triplet"]["length_mm"] == pytest.approx(triplet["length_mm"], rel=1e-12)
    assert estimate["triplet"]["length_error_mm"] == pytest.approx(
        triplet["length_stat_mm"], rel=1e-12
    )
    assert estimate["triplet"]["cycles"] == triplet["cycles"]
    (dt1, dt2) = estimate["triplet"]["dt"].values()
    assert (dt1["value_ps"], dt2["value_ps"]) == pytest.approx(
        (triplet["dt1_ps"], triplet["dt2_ps"]), rel=1e-12
    )
    assert estimate["pair"]["p_MeV"] == pytest.approx(pair["p_MeV"], rel=1e-12)
    ((name, dt),) = estimate["pair"]["dt"].items()
    assert name == "pi-e"
    assert (dt["value_ps"], dt["error_ps"]) == pytest.approx(
        (pair["dt_ps"], pair["dt_error_ps"]), rel=1e-12
    )
    assert estimate["pair"]["cycles"] == pair["cycles"]


def test_stages_wait_for_their_species(small_chain: tuple[Path, dict[str, Any]]) -> None:
    phases, config = _phases(small_chain[0], SMALL)
    del phases["triplet"]["d"]
    estimate = current_estimates(config, phases)
    assert estimate == {
        "triplet": {"status": "waiting for d"},
        "pair": {"status": "waiting for the triplet's path"},
    }
    phases, _ = _phases(small_chain[0], SMALL)
    phases["pair"]["pi"] = phases["pair"]["pi"][:1]  # one phase has no standard error
    assert current_estimates(config, phases)["pair"] == {"status": "waiting for pi"}


def test_a_refused_cycle_is_shown_not_raised(small_chain: tuple[Path, dict[str, Any]]) -> None:
    """A stated momentum 40 MeV/c off with a 0.1 MeV/c prior: no RF cycle combination is
    compatible; the page shows the solver's reason."""
    phases, config = _phases(small_chain[0], SMALL)
    wrong = from_dict(
        {
            **config.to_dict(),
            "triplet": {
                **config.to_dict()["triplet"],
                "nominal_momentum_MeV": (config.triplet.momentum + 40 * MeV) / MeV,
                "p_prior_MeV": 0.1,
            },
        }
    )
    estimate = current_estimates(wrong, phases)
    assert "prior" in estimate["triplet"]["status"], estimate
    assert estimate["pair"] == {"status": "waiting for the triplet's path"}


def test_the_model_following_the_run_ends_with_the_estimate_of_its_files(
    small_chain: tuple[Path, dict[str, Any]],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The run's files appear one by one (copies, each renamed into place): the stages wait
    for their species, the estimate is solved only after a poll that read positions files,
    and it ends equal to current_estimates of the same files' phases and configuration."""
    from rfpmt.monitor import RunModel, model

    solved: list[int] = []

    def counted(config: RunConfig, phases: Any) -> dict[str, dict[str, Any]]:
        solved.append(1)
        return current_estimates(config, phases)

    monkeypatch.setattr(model, "current_estimates", counted)
    folder = small_chain[0]
    watched = RunModel([tmp_path])
    assert watched.poll() == []
    assert watched.snapshot()["estimate"] == {}
    assert solved == []
    names = sorted(p.name for p in folder.glob("positions_*.h5"))
    names += sorted(p.name for p in folder.glob("hits_*.h5"))[:1]
    for name in names:
        shutil.copyfile(folder / name, tmp_path / f".{name}.copy")
        (tmp_path / f".{name}.copy").rename(tmp_path / name)
        before = len(solved)
        assert [p.name for p in watched.poll()] == [name]
        assert len(solved) == before + name.startswith("positions_")
        assert watched.poll() == []
        assert len(solved) == before + name.startswith("positions_")
        if name == names[0]:  # positions_pair_e.h5: both stages wait
            assert watched.snapshot()["estimate"] == {
                "triplet": {"status": "waiting for e+, p, d"},
                "pair": {"status": "waiting for pi"},
            }
    phases, config = _phases(folder, SMALL)
    snapshot = watched.snapshot()
    assert snapshot["estimate_status"] is None
    assert snapshot["estimate"] == current_estimates(config, phases)
    assert "length_mm" in snapshot["estimate"]["triplet"]
    json.dumps(snapshot)
