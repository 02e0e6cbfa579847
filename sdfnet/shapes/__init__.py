"""Procedural shape families: parametric CSG solids (manifold3d), watertight and reproducible
from (family, parameters, seed), in the dataset frame (``sdfnet.frame``).

One module per family (``chair``, ``table``, ...) holds its parameters and its builder;
``csg`` the building blocks they share; ``spec`` how a family is specified; ``build`` the
draw-check-redraw loop that makes one clean mesh; ``analytic`` exact SDFs for tests.
"""

from sdfnet.shapes.analytic import box_sdf, sphere_sdf, torus_sdf
from sdfnet.shapes.build import Shape, make_shape
from sdfnet.shapes.families import FAMILIES, family, shape_seed
from sdfnet.shapes.spec import Choice, Family, Range

__all__ = ["FAMILIES", "Choice", "Family", "Range", "Shape", "box_sdf", "family", "make_shape", "shape_seed",
           "sphere_sdf", "torus_sdf"]
