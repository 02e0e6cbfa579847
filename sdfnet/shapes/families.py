"""The registry of shape families and the per-shape seed."""

from __future__ import annotations

import zlib

from sdfnet.errors import SdfnetError
from sdfnet.shapes import bottle, cabinet, chair, lamp, mug, primitives, shelf, stool, table
from sdfnet.shapes.spec import Family

FAMILIES: dict[str, Family] = {f.name: f for f in [
    chair.FAMILY, table.FAMILY, mug.FAMILY, lamp.FAMILY, bottle.FAMILY, shelf.FAMILY, stool.FAMILY, cabinet.FAMILY,
    primitives.FAMILY,
]}
"""Every family by name, in the order ``sdfnet families`` lists them."""


def family(name: str) -> Family:
    """Look up a family by name, with a one-line error listing the known ones."""
    if name not in FAMILIES:
        raise SdfnetError(f"unknown family '{name}' (known: {', '.join(FAMILIES)})")
    return FAMILIES[name]


def shape_seed(dataset_seed: int, family_name: str, index: int) -> int:
    """The per-shape seed: a stable function of (dataset seed, family, index)."""
    return (int(dataset_seed) * 1_000_003 + zlib.crc32(family_name.encode()) + int(index)) % 2**31
