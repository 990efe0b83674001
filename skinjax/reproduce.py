"""``skinjax reproduce``: placeholder until the reproduction issue lands."""
from __future__ import annotations

import argparse


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.set_defaults(fn=main)


def main(args) -> int:
    raise NotImplementedError
