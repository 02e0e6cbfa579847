"""How a family is specified: its parameters (``Range``, ``Choice``) and its builder (``Family``)."""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np


@dataclasses.dataclass(frozen=True)
class Range:
    """A continuous parameter drawn uniformly from [lo, hi] (frame units unless stated)."""
    lo: float
    hi: float
    doc: str = ""

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.lo, self.hi))

    def describe(self) -> str:
        return f"[{self.lo:g}, {self.hi:g}]"


@dataclasses.dataclass(frozen=True)
class Choice:
    """A discrete structural parameter drawn from ``options``: uniformly, or with the
    probabilities ``weights`` (one per option, summing to 1) where real objects are lopsided
    (nearly every real mug has a handle)."""
    options: tuple
    doc: str = ""
    weights: tuple | None = None

    def __post_init__(self):
        if self.weights is not None and (len(self.weights) != len(self.options)
                                         or min(self.weights) < 0 or abs(sum(self.weights) - 1.0) > 1e-9):
            raise ValueError(f"Choice weights {self.weights} must be one non-negative number per option, summing to 1")

    def draw(self, rng: np.random.Generator):
        if self.weights is None:  # one integer draw, as before weights existed: same shapes
            return self.options[int(rng.integers(len(self.options)))]
        return self.options[int(np.searchsorted(np.cumsum(self.weights), rng.random(), side="right"))]

    def describe(self) -> str:
        if self.weights is None:
            return "{" + ", ".join(str(o) for o in self.options) + "}"
        return "{" + ", ".join(f"{o} ({w:.0%})" for o, w in zip(self.options, self.weights)) + "}"


@dataclasses.dataclass(frozen=True)
class Family:
    """A parametric shape family: ``build(params, segments)`` returns a manifold3d solid, z up,
    standing on z = 0 and centred on the z axis (converted to the dataset frame by ``make_shape``).
    ``height_m``: real objects' overall height in metres, drawn log-uniformly apart from the
    proportions (``build.real_height``): what ``sdfnet generate`` sizes each shape by."""
    name: str
    doc: str
    params: dict
    build: Callable
    height_m: Range = Range(0.1, 1.0, "overall height (metres)")
