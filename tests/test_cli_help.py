"""Every option of every `cosim` command carries a help string (the passthrough commands included)."""

from __future__ import annotations

import argparse
import importlib

import pytest

# `cosim train`, `cosim eval` and `cosim ship` parse their own arguments (cosim.cli passes them on).
PARSERS = ("cosim.cli", "learning.train", "learning.evaluate", "learning.ship", "cosim.bench.results")


def options_without_help(parser: argparse.ArgumentParser, path: str) -> list[str]:
    """`command option` for each argument of ``parser`` and its subcommands with no help text."""
    missing: list[str] = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                missing += options_without_help(sub, f"{path} {name}")
        elif not action.help and action.dest != "help":
            missing.append(f"{path} {'/'.join(action.option_strings) or action.dest}")
    return missing


@pytest.mark.parametrize("module", PARSERS)
def test_every_option_has_help(module):
    parser = importlib.import_module(module).build_parser()
    assert options_without_help(parser, module) == []


def test_checker_finds_an_option_without_help():
    parser = argparse.ArgumentParser()
    parser.add_argument("--documented", help="has help")
    sub = parser.add_subparsers()
    child = sub.add_parser("child")
    child.add_argument("--bare")
    child.add_argument("target")
    assert options_without_help(parser, "tool") == ["tool child --bare", "tool child target"]
