"""Shared conventions of the ``coopnav`` subcommands: program name, defaults in help, ``--version``."""

from __future__ import annotations

import argparse
from importlib.metadata import PackageNotFoundError, version


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Keeps the module docstring's layout and shows every option's default."""


def package_version() -> str:
    """The installed coopnav_env version (``"unknown"`` when run from a tree that is not installed)."""
    try:
        return version("coopnav_env")
    except PackageNotFoundError:
        return "unknown"


def make_parser(subcommand: str | None, description: str | None) -> argparse.ArgumentParser:
    """A parser for ``coopnav <subcommand>`` (``None``: ``coopnav`` itself): defaults in help, ``--version``."""
    prog = "coopnav" if subcommand is None else f"coopnav {subcommand}"
    parser = argparse.ArgumentParser(prog=prog, description=description, formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"coopnav_env {package_version()}")
    return parser
