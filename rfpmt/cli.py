"""The ``rfpmt`` command line.

Subcommands live in :mod:`rfpmt.commands`, one module each, discovered at start-up (a module
that fails to import is reported on stderr and left out; the others work). A command module
defines

``COMMAND``
    tuple of words, e.g. ``("mc", "pair")`` for ``rfpmt mc pair``;
``HELP``
    one line of help;
``add_arguments(parser)``
    adds its options to an :class:`argparse.ArgumentParser`;
``run(args) -> int``
    does the work and returns the exit status.

Command modules import heavy dependencies inside ``run`` so that ``rfpmt --help`` stays fast.
Library errors (:class:`rfpmt.errors.RfpmtError`) become a one-line message and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence
from types import ModuleType

import rfpmt
import rfpmt.commands
from rfpmt.errors import RfpmtError

GROUP_HELP = {
    "mc": "calibration Monte Carlo of a spectrometer (pair or triplet)",
    "sim": "simulate detector stages (Cherenkov light, waveforms)",
    "sc": "slow control over CAN",
    "tpx3": "Timepix3 raw data: decode and cluster",
    "fw": "bit-accurate firmware models",
}


def _command_modules() -> list[ModuleType]:
    """The command modules that import; a broken one is reported and left out.

    One module that fails to import (a missing optional dependency, a bug) must not take
    every other command down with it: it gets a warning on stderr and its command is absent.
    """
    modules = []
    for info in pkgutil.iter_modules(rfpmt.commands.__path__):
        if info.name.startswith("_"):
            continue
        try:
            modules.append(importlib.import_module(f"rfpmt.commands.{info.name}"))
        except Exception as error:  # noqa: BLE001 - whatever breaks one module is reported
            print(
                f"rfpmt: warning: command module {info.name!r} cannot be loaded "
                f"({type(error).__name__}: {error}); its command is not available",
                file=sys.stderr,
            )
    return sorted(modules, key=lambda m: m.COMMAND)


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser with every discovered subcommand."""
    parser = argparse.ArgumentParser(
        prog="rfpmt",
        description=(
            "RF photomultiplier readout and absolute momentum calibration of magnetic "
            "spectrometers by time of flight. Units on options: give them ('853 cm', '10 ps')."
        ),
    )
    parser.add_argument("--version", action="version", version=f"rfpmt {rfpmt.__version__}")
    top = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    groups: dict[str, argparse._SubParsersAction[argparse.ArgumentParser]] = {}
    for module in _command_modules():
        words: tuple[str, ...] = module.COMMAND
        if len(words) == 1:
            sub = top.add_parser(words[0], help=module.HELP, description=module.HELP)
        else:
            group, leaf = words
            if group not in groups:
                group_parser = top.add_parser(group, help=GROUP_HELP.get(group, group))
                groups[group] = group_parser.add_subparsers(
                    dest=f"{group}_command", metavar="SUBCOMMAND", required=True
                )
            sub = groups[group].add_parser(leaf, help=module.HELP, description=module.HELP)
        module.add_arguments(sub)
        sub.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``rfpmt`` command line and return its exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status: int = args._run(args)
    except RfpmtError as error:
        print(f"rfpmt: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rfpmt: interrupted", file=sys.stderr)
        return 130
    return status
