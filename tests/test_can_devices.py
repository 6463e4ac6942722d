"""Device dynamics in simulated time: ramps, trips, interlock chain, PLL lock."""

from __future__ import annotations

import math

import pytest
from hepunits import kelvin, microampere, millibar, ms, ohm, s, volt

from rfpmt.slow_control import devices as dev
from rfpmt.slow_control.errors import DeviceStateError, DeviceValueError
from rfpmt.slow_control.object_dictionary import device_defaults, load_object_dictionary

STEP = dev.HvSupply.step


def _model(device: str) -> dev.DeviceModel:
    kind = {"hv": dev.HvSupply, "rf": dev.RfDriver, "env": dev.Environment}[device]
    model = kind(device_defaults(load_object_dictionary(device)))
    model.advance_to(0.0)
    return model


def _emcy_log(model: dev.DeviceModel) -> list[tuple[int, bytes]]:
    log: list[tuple[int, bytes]] = []
    model.add_emcy_listener(lambda code, data: log.append((code, data)))
    return log


def test_power_on_values_come_from_the_eds() -> None:
    hv = _model("hv")
    assert hv.read(dev.HV_RAMP_RATE, 1) == 10.0
    assert hv.read(dev.HV_TRIP_CURRENT, 4) == 50.0
    assert hv.read(dev.HV_TRIP_TIME, 2) == 100
    assert hv.read(dev.HV_STATUS, 1) == 0


def test_ramp_is_linear_at_the_ramp_rate() -> None:
    hv = _model("hv")
    hv.write_at(0.0, dev.HV_VOLTAGE_SET, 1, 1000.0)
    hv.write_at(0.0, dev.HV_RAMP_RATE, 1, 100.0)
    hv.write_at(0.0, dev.HV_COMMAND, 1, 1)
    # 100 V/s for 5 s: exactly half way, still ramping; the load is 10 GOhm
    assert hv.read_at(5 * s, dev.HV_VOLTAGE, 1) == pytest.approx(500.0, rel=1e-12)
    assert hv.read(dev.HV_CURRENT, 1) == pytest.approx(500 * volt / (10e9 * ohm) / microampere)
    assert hv.read(dev.HV_STATUS, 1) == dev.HV_ON | dev.HV_RAMPING
    assert hv.read_at(10 * s + STEP, dev.HV_VOLTAGE, 1) == pytest.approx(1000.0, rel=1e-12)
    assert hv.read(dev.HV_STATUS, 1) == dev.HV_ON
    assert hv.read(dev.HV_EVENTS, 1) == dev.HV_ON | dev.HV_RAMPING  # latched rising edges
    hv.write_at(11 * s, dev.HV_COMMAND, 1, 0)  # off: ramps down at the same rate
    assert hv.read_at(13 * s, dev.HV_VOLTAGE, 1) == pytest.approx(800.0, rel=1e-12)


def test_trip_after_trip_time_then_latched_until_cleared() -> None:
    hv = _model("hv")
    log = _emcy_log(hv)
    mcp_out = hv.channel_number("MCP-out")
    for index, value in [
        (dev.HV_VOLTAGE_SET, 2000.0),
        (dev.HV_RAMP_RATE, 100.0),
        (dev.HV_TRIP_CURRENT, 5.0),
        (dev.HV_TRIP_TIME, 100),
        (dev.HV_COMMAND, 1),
    ]:
        hv.write_at(0.0, index, mcp_out, value)
    # 200 MOhm load: I > 5 uA once V > 1000 V, i.e. from t = 10 s; trip 100 ms later
    hv.advance_to(10.1 * s - 2 * STEP)
    assert hv.read(dev.HV_STATUS, mcp_out) & dev.HV_LIMIT
    assert not hv.read(dev.HV_STATUS, mcp_out) & dev.HV_TRIP
    assert log == []
    hv.advance_to(10.1 * s + 2 * STEP)
    status = hv.read(dev.HV_STATUS, mcp_out)
    assert status & dev.HV_TRIP
    assert not status & dev.HV_ON
    assert log == [(dev.EMCY_OVER_CURRENT, bytes([mcp_out]))]
    assert hv.error_register & dev.ERROR_CURRENT
    v_trip = 1010.0  # 10.1 s at 100 V/s
    # exponential discharge with the 50 ms load time constant
    voltage = hv.read_at(10.1 * s + 50 * ms, dev.HV_VOLTAGE, mcp_out)
    assert voltage == pytest.approx(v_trip / math.e, rel=0.02)
    with pytest.raises(DeviceStateError, match="trip latched"):
        hv.write_at(11 * s, dev.HV_COMMAND, mcp_out, 1)
    hv.write_at(11 * s, dev.HV_EVENTS, mcp_out, dev.HV_TRIP)
    assert hv.error_register == 0
    assert log[-1] == (dev.EMCY_RESET, b"")
    hv.write_at(11 * s, dev.HV_COMMAND, mcp_out, 1)
    assert hv.read(dev.HV_STATUS, mcp_out) & dev.HV_ON


def test_leakage_fault_trips_a_channel() -> None:
    hv = _model("hv")
    hv.write_at(0.0, dev.HV_VOLTAGE_SET, 1, 1000.0)
    hv.write_at(0.0, dev.HV_RAMP_RATE, 1, 100.0)
    hv.write_at(0.0, dev.HV_COMMAND, 1, 1)
    hv.advance_to(11 * s)
    assert hv.read(dev.HV_STATUS, 1) == dev.HV_ON
    hv.set_leakage("photocathode", 12.5e6 * ohm, 11 * s)  # 1000 V / 12.5 MOhm = 80 uA > 50 uA
    hv.advance_to(11 * s + 100 * ms - 2 * STEP)
    assert not hv.read(dev.HV_STATUS, 1) & dev.HV_TRIP  # below the 100 uA current limit
    hv.advance_to(11 * s + 100 * ms + 2 * STEP)
    assert hv.read(dev.HV_STATUS, 1) & dev.HV_TRIP


def test_refused_input_sets_input_error_until_next_good_write() -> None:
    hv = _model("hv")
    hv.refuse_input(dev.HV_VOLTAGE_SET, 2)
    assert hv.read(dev.HV_STATUS, 2) == dev.HV_INPUT_ERROR
    hv.write_at(0.0, dev.HV_VOLTAGE_SET, 2, 10.0)
    assert hv.read(dev.HV_STATUS, 2) == 0
    assert hv.read(dev.HV_EVENTS, 2) == dev.HV_INPUT_ERROR


def test_unknown_channel_is_an_error() -> None:
    hv = _model("hv")
    assert isinstance(hv, dev.HvSupply)
    with pytest.raises(DeviceValueError, match="channel='MCP' is not an HV channel"):
        hv.channel_number("MCP")


def test_pressure_rise_opens_the_chain_at_the_analytic_time() -> None:
    env = _model("env")
    hv = _model("hv")
    assert isinstance(env, dev.Environment)
    assert isinstance(hv, dev.HvSupply)
    env.add_chain_listener(hv.set_interlock)
    env_log, hv_log = _emcy_log(env), _emcy_log(hv)
    hv.write_at(0.0, dev.HV_VOLTAGE_SET, 1, 100.0)
    hv.write_at(0.0, dev.HV_RAMP_RATE, 1, 100.0)
    hv.write_at(0.0, dev.HV_COMMAND, 1, 1)
    env.set_pressure_target(1e-3 * millibar, 0.0)
    p0, pt, threshold, tau = 1e-7, 1e-3, 1e-5, 10.0  # mbar, s
    t_open = tau * math.log((p0 - pt) / (threshold - pt)) * s
    env.advance_to(t_open - 1 * ms)
    assert env.read(dev.ENV_CHAIN, 0) == 1
    env.advance_to(t_open + 1 * ms)
    assert env.read(dev.ENV_CHAIN, 0) == 0
    assert env.read(dev.ENV_INPUTS, 0) == dev.ENV_ALL_OK & ~dev.ENV_VACUUM_OK
    assert env_log == [(dev.EMCY_EXTERNAL, bytes([dev.ENV_ALL_OK & ~dev.ENV_VACUUM_OK]))]
    assert hv_log == [(dev.EMCY_EXTERNAL, b"")]
    assert hv.time == pytest.approx(t_open, abs=2.0)  # driven at the crossing (+ 1 ns)
    assert hv.read(dev.HV_STATUS, 1) & dev.HV_INTERLOCK
    assert not hv.read(dev.HV_COMMAND, 1)
    with pytest.raises(DeviceStateError, match="interlock input is open"):
        hv.write_at(t_open + 1 * ms, dev.HV_COMMAND, 1, 1)
    with pytest.raises(DeviceStateError, match="not all ok"):
        env.write_at(t_open + 1 * ms, dev.ENV_RESET, 0, 1)
    env.set_pressure_target(1e-7 * millibar, t_open + 1 * ms)
    env.advance_to(t_open + 200 * s)
    assert env.read(dev.ENV_CHAIN, 0) == 0  # latched
    env.write_at(t_open + 200 * s, dev.ENV_RESET, 0, 1)
    assert env.read(dev.ENV_CHAIN, 0) == 1
    assert env_log[-1] == (dev.EMCY_RESET, b"")
    hv.write_at(t_open + 200 * s, dev.HV_EVENTS, 1, 0x3F)
    hv.write_at(t_open + 200 * s, dev.HV_COMMAND, 1, 1)
    assert hv.read(dev.HV_STATUS, 1) & dev.HV_ON


def test_temperature_and_door_inputs() -> None:
    env = _model("env")
    assert isinstance(env, dev.Environment)
    env.set_temperature_target("MCP", (22.0 + 60.0) * kelvin + dev.CELSIUS_ZERO, 0.0)
    # from 22 degC towards 82 degC with tau 60 s: crosses 45 degC at 60 ln(60/37) s
    t_hot = 60 * math.log(60 / 37) * s
    env.advance_to(t_hot - 1 * ms)
    assert env.read(dev.ENV_INPUTS, 0) & dev.ENV_TEMPERATURE_OK
    env.advance_to(t_hot + 1 * ms)
    assert not env.read(dev.ENV_INPUTS, 0) & dev.ENV_TEMPERATURE_OK
    assert env.error_register & dev.ERROR_TEMPERATURE
    env2 = _model("env")
    assert isinstance(env2, dev.Environment)
    env2.set_door(False, 1 * s)
    assert env2.read(dev.ENV_CHAIN, 0) == 0
    env2.set_door(True, 2 * s)
    env2.set_emergency_stop(True, 3 * s)
    with pytest.raises(DeviceStateError, match="0b0111"):
        env2.write_at(3 * s, dev.ENV_RESET, 0, 1)


def test_rf_divider_relock_and_reference_loss() -> None:
    rf = _model("rf")
    assert isinstance(rf, dev.RfDriver)
    log = _emcy_log(rf)
    rf.advance_to(rf.lock_time)  # power-on lock
    assert rf.read(dev.RF_LOCK, 0) == 1
    assert rf.read(dev.RF_FREQUENCY, 0) == 2449e6 / 4
    rf.write_at(1 * s, dev.RF_DIVIDER, 0, 3)
    assert rf.read(dev.RF_LOCK, 0) == 0
    assert rf.read_at(1 * s + rf.lock_time, dev.RF_LOCK, 0) == 1
    assert rf.read(dev.RF_FREQUENCY, 0) == 2449e6 / 3
    assert log == []  # a commanded relock is no emergency
    rf.write_at(2 * s, dev.RF_AMPLITUDE_SET, 0, 20.0)
    rf.write_at(2 * s, dev.RF_COMMAND, 0, 1)
    assert rf.read_at(2 * s + 10 * rf.settle_time, dev.RF_AMPLITUDE, 0) == pytest.approx(
        20.0 * (1 - math.exp(-10)), rel=1e-6
    )
    with pytest.raises(DeviceStateError, match="switch the output off"):
        rf.write_at(3 * s, dev.RF_DIVIDER, 0, 4)
    rf.set_reference(False, 3 * s)
    assert log == [(dev.EMCY_PLL_UNLOCK, bytes([3]))]
    assert rf.read(dev.RF_LOCK_LOSSES, 0) == 1
    assert rf.read_at(3 * s + 20 * rf.settle_time, dev.RF_AMPLITUDE, 0) < 1e-6  # muted
    rf.set_reference(True, 4 * s)
    rf.advance_to(4 * s + rf.lock_time)
    assert rf.read(dev.RF_LOCK, 0) == 1
    assert log[-1] == (dev.EMCY_RESET, b"")


def test_simulated_clock_refuses_to_go_back() -> None:
    clock = dev.SimulatedClock()
    assert clock.advance(5 * ms) == 5 * ms
    with pytest.raises(DeviceValueError, match="must be >= 0"):
        clock.advance(-1 * ms)
