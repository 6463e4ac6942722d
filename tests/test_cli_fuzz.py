"""Hostile values for every option of every subcommand, generated from the parser itself.

The cases are derived from :func:`rfpmt.cli.build_parser`: every subcommand and every action
that takes a value, so an option is covered the day it is added. Each case runs the parse
and check stages in this process (``main(argv, check_only=True)``, which never starts the
work), in an empty working folder, under a time limit. Whatever the value, the command line
must end with status 0, 1 or 2, never a traceback; a refusal is one line on stderr; nothing is
written. Values that an option's declared range excludes (:class:`rfpmt.core.validation.Validator`)
must be refused with status 2.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
from collections.abc import Iterator
from pathlib import Path
from types import FrameType

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rfpmt.cli import build_parser, main
from rfpmt.core.units import parse_quantity
from rfpmt.core.validation import Validator

TIME_LIMIT = 30
"""Seconds one case may take before it counts as a hang (a case takes milliseconds)."""

HOSTILE = {
    "zero": "0",
    "negative": "-1",
    "nan": "nan",
    "inf": "inf",
    "-inf": "-inf",
    "huge": "1e308",
    "overflow": "1e999",
    "empty": "",
    "unknown unit": "5 furlongs",
    "wrong unit": "3 ns",
    "non-UTF-8": os.fsdecode(b"\xff\xfe"),
}

# a valid command line per subcommand; a new subcommand must add one (see test_every_leaf)
BASE: dict[tuple[str, ...], list[str]] = {
    ("convert",): ["waveforms.h5", "-o", "converted.h5"],
    ("demo",): ["--out", "demo-out"],
    ("fw", "cfd"): [],
    ("inspect",): ["waveforms.h5"],
    ("mc", "pair"): [],
    ("mc", "triplet"): [],
    ("monitor",): ["."],
    ("plan",): [
        *("--species", "e", "pi", "--p", "133 MeV/c", "--length", "853 cm"),
        *("--sigma-t", "10 ps", "--target-dp-over-p", "1e-4"),
    ],
    ("process",): ["waveforms.h5", "-o", "hits.h5"],
    ("rates",): [],
    ("run",): ["run.toml", "--out", "run-out"],
    ("show",): ["waveforms.h5", "-o", "wf.png"],
    ("sc", "ioc"): ["--port", "1", "--timeout", "50 ms"],
    ("sc", "monitor"): ["--port", "1", "--timeout", "50 ms"],
    ("sc", "ramp"): ["anode gap", "10 V", "--port", "1", "--timeout", "50 ms"],
    ("sc", "set"): ["hv.photocathode.voltage", "1 V", "--port", "1", "--timeout", "50 ms"],
    ("sc", "simulate"): ["--port", "1", "--duration", "1 s"],
    ("sc", "status"): ["--port", "1", "--timeout", "50 ms"],
    ("sim", "cherenkov"): [],
    ("sim", "waveforms"): ["-o", "wf.h5"],
    ("tpx3", "cluster"): ["pixels.tpx3", "-o", "clusters.h5"],
    ("tpx3", "decode"): ["pixels.tpx3", "-o", "decoded.h5"],
}

SC = ("sc",)
"""Slow-control commands: their options are fuzzed, but their option types are not ours."""


def _leaves(
    parser: argparse.ArgumentParser, words: tuple[str, ...] = ()
) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    subparsers = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subparsers:
        yield words, parser
        return
    for name, sub in subparsers[0].choices.items():
        yield from _leaves(sub, (*words, name))


PARSER = build_parser()
LEAVES = dict(_leaves(PARSER))


def _value_actions(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [
        action
        for action in parser._actions
        if action.nargs != 0
        and not isinstance(action, argparse._HelpAction | argparse._VersionAction)
    ]


def _name(action: argparse.Action) -> str:
    return action.option_strings[-1] if action.option_strings else action.dest


CASES = [
    pytest.param(words, _name(action), label, id=f"{' '.join(words)} {_name(action)} {label}")
    for words, leaf in LEAVES.items()
    for action in _value_actions(leaf)
    for label in HOSTILE
]


def _must_refuse(action: argparse.Action, text: str) -> bool:
    """Whether the option's declared type must refuse ``text`` (False where it may accept)."""
    validator = action.type
    if action.choices is not None:
        return text not in action.choices
    if not isinstance(validator, Validator):
        return False
    if text == HOSTILE["non-UTF-8"] or not text.strip():
        return True
    if validator.kind not in ("integer", "number", "quantity"):
        return False
    try:
        value = float(text)
    except ValueError:  # a unit: only a quantity of that dimension may accept it
        if validator.dimension is None:
            return True
        try:
            value = parse_quantity(text, validator.dimension)
        except ValueError:
            return True
    else:
        if validator.kind == "quantity" and validator.bare_unit is None:
            return True  # a quantity needs its unit
        if validator.bare_unit is not None:
            value *= parse_quantity(f"1 {validator.bare_unit}", str(validator.dimension))
    return not (math.isfinite(value) and validator.contains(value))


def _argv(words: tuple[str, ...], leaf: argparse.ArgumentParser, name: str, text: str) -> list[str]:
    """The base command line of ``words`` with option or positional ``name`` set to ``text``."""
    base = list(BASE[words])
    action = next(a for a in _value_actions(leaf) if _name(a) == name)
    count = action.nargs if isinstance(action.nargs, int) else 1
    if action.option_strings:
        for flag in action.option_strings:  # drop the base's own value of this option
            while flag in base:
                index = base.index(flag)
                del base[index : index + 1 + count]
        return [*words, *base, name, *[text] * count]
    positionals = [a for a in _value_actions(leaf) if not a.option_strings]
    index = positionals.index(action)
    base[index] = text  # the bases give the positionals first, one word each
    return [*words, *base]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with the inputs that the base command lines name (made once: the cases only
    parse and check, and each asserts that it wrote nothing)."""
    folder = tmp_path_factory.mktemp("fuzz")
    wave = ["sim", "waveforms", "--events", "1", "--samples", "512", "--no-progress"]
    assert main([*wave, "-o", str(folder / "waveforms.h5")]) == 0
    (folder / "pixels.tpx3").write_bytes(bytes(64))
    (folder / "run.toml").write_text("")
    return folder


@pytest.fixture
def workdir(
    inputs: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> Path:
    """The working folder of a case: the inputs' folder, stdout of its making discarded."""
    monkeypatch.chdir(inputs)
    capsys.readouterr()
    return inputs


class Hang(Exception):
    """A case ran over :data:`TIME_LIMIT`."""


def _alarm(_number: int, _frame: FrameType | None) -> None:
    raise Hang


def test_every_leaf_has_a_base_command_line() -> None:
    assert set(LEAVES) == set(BASE), "add a valid command line for the new subcommand to BASE"


@pytest.mark.parametrize("words", list(BASE), ids=" ".join)
def test_every_base_command_line_passes_its_checks(
    words: tuple[str, ...], workdir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A base that its command refused would make every refusal below meaningless."""
    before = sorted(p.name for p in workdir.iterdir())
    assert main([*words, *BASE[words]], check_only=True, parser=PARSER) == 0, (
        capsys.readouterr().err
    )
    assert sorted(p.name for p in workdir.iterdir()) == before


@pytest.mark.parametrize("words", [w for w in LEAVES if w[:1] != SC], ids=" ".join)
def test_every_option_value_is_validated(words: tuple[str, ...]) -> None:
    """Every option that takes a value has a validator, choices, or a parser of ours."""
    for action in _value_actions(LEAVES[words]):
        assert action.type is not None or action.choices is not None, (
            f"rfpmt {' '.join(words)} {_name(action)} takes any text: give it a validator"
        )
        assert action.type not in (int, float, str), (
            f"rfpmt {' '.join(words)} {_name(action)}: {action.type} checks no range"
        )


@pytest.mark.parametrize(("words", "name", "label"), CASES)
def test_hostile_value(
    words: tuple[str, ...],
    name: str,
    label: str,
    workdir: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    leaf = LEAVES[words]
    text = HOSTILE[label]
    argv = _argv(words, leaf, name, text)
    before = sorted(p.name for p in workdir.iterdir())
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(TIME_LIMIT)
    try:
        status = main(argv, check_only=True, parser=PARSER)
    except SystemExit as done:
        status = done.code if isinstance(done.code, int) else 2
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    captured = capsys.readouterr()
    assert status in (0, 1, 2), captured.err
    assert "Traceback" not in captured.err, captured.err
    assert "internal error" not in captured.err, captured.err
    if status:
        assert len(captured.err.splitlines()) == 1, captured.err
    action = next(a for a in _value_actions(leaf) if _name(a) == name)
    if _must_refuse(action, text):
        assert status == 2, f"rfpmt {' '.join(argv)} was accepted"
    assert sorted(p.name for p in workdir.iterdir()) == before  # nothing written


NUMERIC = [
    (words, action)
    for words, leaf in LEAVES.items()
    if words[:1] != SC
    for action in _value_actions(leaf)
    if isinstance(action.type, Validator) and action.type.kind in ("integer", "number", "quantity")
]


@given(
    index=st.integers(0, len(NUMERIC) - 1),
    text=st.text(st.characters(codec="utf-8"), max_size=12)
    | st.floats().map(str)
    | st.integers().map(str),
)
def test_numeric_validators_never_raise_anything_else(index: int, text: str) -> None:
    """Any text given to a numeric option is a value in range or an OptionError (a usage
    error that argparse turns into one line), never another exception."""
    from rfpmt.core.validation import OptionError

    _, action = NUMERIC[index]
    validator = action.type
    assert isinstance(validator, Validator)
    try:
        value = validator(text)
    except OptionError:
        return
    assert math.isfinite(value)
    assert validator.contains(value)
