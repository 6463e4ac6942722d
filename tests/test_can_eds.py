"""The EDS files: present as package data, complete limits, consistent PDO mappings."""

from __future__ import annotations

import configparser
import logging
import re

import canopen
import pytest
from canopen.objectdictionary import datatypes

from rfpmt.slow_control.devices import HV_VOLTAGE_LIMIT, HvSupply
from rfpmt.slow_control.errors import DeviceValueError
from rfpmt.slow_control.object_dictionary import (
    COB_ID_EXTENDED,
    DEVICE_NODE_IDS,
    SDO_CHANNELS,
    device_defaults,
    eds_limits,
    eds_path,
    iter_variables,
    load_object_dictionary,
    pdo_mappings,
    sdo_channel_cob_ids,
)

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
            assert low < high or section == "1003sub0", section  # 1003:0 takes only 0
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
    with pytest.raises(DeviceValueError, match="device='psu' is not known"):
        eds_path("psu")


@pytest.mark.parametrize("device", DEVICES)
def test_strict_configparser_reads_every_eds_and_no_description_has_an_equals_sign(
    device: str,
) -> None:
    # the default ConfigParser: '=' and ':' delimiters, strict, %-interpolation
    parser = configparser.ConfigParser()
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read(eds_path(device))
    descriptions = {
        section: parser[section]["Description"]
        for section in parser.sections()
        if "Description" in parser[section]
    }
    assert len(descriptions) >= 5
    assert {section: text for section, text in descriptions.items() if "=" in text} == {}
    # every value reads back as the raw line has it (no ':' or '%' surprises)
    lines = eds_path(device).read_text().splitlines()
    assert sum(line.startswith("Description=") for line in lines) == len(descriptions)
    for line in (line for line in lines if line.startswith("Description=")):
        assert line.removeprefix("Description=") in descriptions.values()


def _whole(value: float | None) -> bool:
    return value is not None and float(value).is_integer()


@pytest.mark.parametrize("device", DEVICES)
def test_canopen_reads_the_real_limits_as_written(device: str) -> None:
    """canopen's own EDS import (no help from load_object_dictionary) has the REAL limits."""
    plain = canopen.import_od(str(eds_path(device)), DEVICE_NODE_IDS[device])
    fractional = []
    for (index, subindex), (low, high) in eds_limits(device).items():
        entry = plain[index]
        var = entry if isinstance(entry, canopen.objectdictionary.ODVariable) else entry[subindex]
        if var.data_type not in datatypes.FLOAT_TYPES:
            continue
        for limit, read in ((low, var.min), (high, var.max)):
            if _whole(limit):
                assert read == limit, var.qualname
            else:
                fractional.append(f"0x{index:04X}:{subindex}")
    # canopen 2.4 reads limits with int(text, 0): a fractional one cannot be written its way
    assert fractional == {"hv": [f"0x2014:{n}" for n in range(1, 5)], "env": ["0x2022:0"] * 2}.get(
        device, []
    )


def test_canopen_enforces_the_real_limits(caplog: pytest.LogCaptureFixture) -> None:
    plain = canopen.import_od(str(eds_path("hv")), 10)
    photocathode = plain[0x2010][1]
    assert (photocathode.min, photocathode.max) == (0, 10000)
    with caplog.at_level(logging.WARNING, logger="canopen.objectdictionary"):
        photocathode.encode_raw(10000.5)
    assert "greater than max value" in caplog.text


@pytest.mark.parametrize("device", DEVICES)
def test_sdo_server_objects_hold_the_channel_cob_ids(device: str) -> None:
    od = load_object_dictionary(device)
    node_id = DEVICE_NODE_IDS[device]
    for channel in range(SDO_CHANNELS + 1):
        record = od[0x1200 + channel]
        flag = COB_ID_EXTENDED if channel else 0
        expected = tuple(cob | flag for cob in sdo_channel_cob_ids(node_id, channel))
        assert (record[1].default, record[2].default) == expected
    assert 0x1200 + SDO_CHANNELS + 1 not in od


def test_power_on_set_values_are_within_the_power_on_ratings() -> None:
    defaults = device_defaults(load_object_dictionary("hv"))
    hv = HvSupply(defaults)
    for (index, subindex), value in defaults.items():
        hv.check(index, subindex, value)  # raises SetValueLimitError if one is not
    assert defaults[(HV_VOLTAGE_LIMIT, 2)] == 1500.0
