"""The EDS files: present as package data, complete limits, consistent PDO mappings."""

from __future__ import annotations

import configparser
import re

import canopen
import pytest
from canopen.objectdictionary import datatypes

from rfpmt.firmware_models.can_nodes import (
    DEVICE_NODE_IDS,
    eds_path,
    iter_variables,
    load_object_dictionary,
    pdo_mappings,
)
from rfpmt.firmware_models.errors import FirmwareValueError

DEVICES = sorted(DEVICE_NODE_IDS)
NUMERIC = set(datatypes.NUMBER_TYPES)


def _sections(device: str) -> configparser.RawConfigParser:
    parser = configparser.RawConfigParser()
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read(eds_path(device))
    return parser


@pytest.mark.parametrize("device", DEVICES)
def test_every_writable_number_has_limits(device: str) -> None:
    parser = _sections(device)
    checked = 0
    for section in parser.sections():
        if not re.fullmatch(r"[0-9A-F]{4}(sub[0-9A-F]+)?", section):
            continue
        if "DataType" not in parser[section]:
            continue
        data_type = int(parser[section]["DataType"], 0)
        if "w" in parser[section]["AccessType"] and data_type in NUMERIC:
            low = (
                float(int(x, 0))
                if (x := parser[section]["LowLimit"]).startswith("0x")
                else float(x)
            )
            high = (
                float(int(y, 0))
                if (y := parser[section]["HighLimit"]).startswith("0x")
                else float(y)
            )
            assert low < high, section
            default = parser[section]["DefaultValue"]
            value = float(int(default, 0)) if default.startswith("0x") else float(default)
            assert low <= value <= high, section
            checked += 1
    assert checked >= 3


@pytest.mark.parametrize("device", DEVICES)
def test_manufacturer_objects_in_range_and_limits_loaded(device: str) -> None:
    od = load_object_dictionary(device)
    manufacturer = [i for i in od.indices if i >= 0x2000]
    assert manufacturer
    assert all(0x2000 <= i <= 0x5FFF for i in manufacturer)
    for var in iter_variables(od):
        if var.writable and var.data_type in NUMERIC:
            assert var.min is not None, var.name
            assert var.max is not None, var.name


@pytest.mark.parametrize("device", DEVICES)
def test_pdo_mappings_fit_frames_and_name_mappable_objects(device: str) -> None:
    od = load_object_dictionary(device)
    node_id = DEVICE_NODE_IDS[device]
    for transmit, base in ((True, 0x180), (False, 0x200)):
        for pdo in pdo_mappings(od, transmit):
            assert 0 < pdo.size <= 8
            assert pdo.cob_id == base + 0x100 * (pdo.number - 1) + node_id
            for index, subindex, bits in pdo.entries:
                entry = od[index]
                var = (
                    entry
                    if isinstance(entry, canopen.objectdictionary.ODVariable)
                    else entry[subindex]
                )
                assert var.pdo_mappable
                assert len(var) == bits
                assert var.writable or transmit


def test_hv_eds_names_the_four_channels() -> None:
    od = load_object_dictionary("hv")
    names = [od[0x2010][sub].name for sub in range(1, 5)]
    assert names == [f"{c} voltage set" for c in ("photocathode", "MCP-in", "MCP-out", "anode gap")]


def test_rf_default_is_master_over_four() -> None:
    od = load_object_dictionary("rf")
    assert od[0x2000].default == 2449e6
    assert od[0x2001].default == 4
    assert od[0x2002].default == 2449e6 / 4 == 612.25e6


def test_eds_path_of_unknown_device() -> None:
    with pytest.raises(FirmwareValueError, match="device='psu' is not known"):
        eds_path("psu")
