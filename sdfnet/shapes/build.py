"""Build one shape: draw a family's parameters from a seed, run its CSG, and keep only a
watertight, connected, cleanly rounded mesh in the canonical frame, with its real size."""

from __future__ import annotations

import dataclasses

import numpy as np

from sdfnet.errors import SdfnetError
from sdfnet.frame import FLOOR_Y, SHAPE_FIT, canonical_transform
from sdfnet.shapes.families import family

SIZE_STREAM = 29
"""The real size is drawn from its own generator, ``default_rng([seed, SIZE_STREAM])``, so the
proportions drawn from ``seed`` are the same whatever sizes a family's range allows."""
# Edges shorter and faces thinner than this are boolean debris for manifold's simplify to
# collapse: the shortest edge a family draws on purpose, a segment of the thinnest pole's
# circle (r = 0.02, 48 segments), is 2.6e-3, so only segment counts past ~10^4 would be touched.
_DEBRIS = 1e-5
# The final mesh must have no vertices closer and no face thinner than this: 16 float32 steps at
# |x| < 1 (2^-24 each), so a consumer's float32 arithmetic cannot flatten or flip a face, and
# 100x trimesh's 1e-8 merge tolerance, so a default trimesh.load merges nothing.
_MIN_FEATURE = 2.0**-20


@dataclasses.dataclass
class Shape:
    """A generated shape in the canonical frame: ``vertices : (v, 3) float64``, ``faces : (f, 3)
    int64``; ``metres_per_unit``: its real size (``frame.metric_transform`` stands it in a room)."""
    family: str
    params: dict
    seed: int
    draws: int
    vertices: np.ndarray
    faces: np.ndarray
    metres_per_unit: float = 1.0


def real_height(family_name: str, seed: int) -> float:
    """The real overall height (metres) of the shape of ``seed``: log-uniform in its family's
    ``height_m`` range (a size prior spread evenly over scale), from its own generator."""
    r = family(family_name).height_m
    u = np.random.default_rng([int(seed), SIZE_STREAM]).random()
    return float(np.exp(np.log(r.lo) + u * (np.log(r.hi) - np.log(r.lo))))


def _mesh_defect(v: np.ndarray, f: np.ndarray) -> str | None:
    """Why the final (float32-rounded) mesh is unfit for consumers, or None if it is clean.

    Clean means: no two vertices within ``_MIN_FEATURE`` (so no loader's vertex merge can fuse
    them), no face thinner than ``_MIN_FEATURE`` over its longest edge (so none is, or rounds
    to, a zero-area sliver), every edge shared by exactly two faces in opposite directions, and
    a positive enclosed volume.
    """
    from scipy.spatial import cKDTree

    gap = cKDTree(v).query(v, k=2)[0][:, 1].min()
    if gap < _MIN_FEATURE:
        return f"two vertices {gap:.1e} apart"
    tri = v[f]
    doubled_area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    longest = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2).max(axis=1)
    height = (doubled_area / longest).min()
    if height < _MIN_FEATURE:
        return f"a face {height:.1e} thin"
    edges = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    directed = np.unique(edges, axis=0)
    reverse = np.unique(edges[:, ::-1], axis=0)
    if len(directed) != len(edges) or not np.array_equal(directed, reverse):
        return "not a closed, consistently oriented surface"
    if np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() <= 0:
        return "non-positive volume"
    return None


def make_shape(family_name: str, seed: int, segments: int = 48, max_draws: int = 50,
               stretch: float = 0.0) -> Shape:
    """Draw parameters from ``seed`` and build one watertight, connected solid in the canonical
    frame (``frame.canonical_transform``), sized by ``real_height``.

    Invalid draws (empty, disconnected, too large for the frame, or whose rounded mesh is not
    clean, see ``_mesh_defect``) are rejected and redrawn from the same generator, so the result
    depends only on (family, seed, segments, stretch).

    ``stretch > 0`` scales each draw by ``exp(U(-stretch, stretch))`` per dataset axis (x, y, z),
    drawn after the parameters, before the checks, and recorded as ``params["stretch"]``. With
    ``stretch = 0`` nothing more is drawn, so the shapes are exactly the unstretched ones.
    """
    if not stretch >= 0.0:
        raise SdfnetError(f"stretch must be >= 0, got {stretch}")
    fam = family(family_name)
    rng = np.random.default_rng(seed)
    for draw in range(1, max_draws + 1):
        params = {k: spec.draw(rng) for k, spec in fam.params.items()}
        solid = fam.build(params, segments).rotate((-90.0, 0.0, 0.0))  # z up -> y up
        if stretch > 0.0:
            factors = [float(np.exp(rng.uniform(-stretch, stretch))) for _ in range(3)]
            solid = solid.scale(tuple(factors))
            params["stretch"] = factors
        if hasattr(solid, "simplify"):  # manifold3d >= 3.0
            # Booleans keep seams between faces of different input solids (a collinear triangle
            # where a shelf's board, panel and back meet) and leave slivers where curved parts
            # cross; as_original() drops the seams so simplify can collapse them.
            solid = solid.as_original().simplify(_DEBRIS)
        if solid.is_empty() or solid.status().name != "NoError" or len(solid.decompose()) != 1:
            continue
        # Float64 out of manifold when it can, so vertices are rounded to float32 once, at the end.
        mesh = solid.to_mesh64() if hasattr(solid, "to_mesh64") else solid.to_mesh()
        v = np.array(mesh.vert_properties[:, :3], dtype=np.float64)
        f = np.asarray(mesh.tri_verts, dtype=np.int64)
        v[:, 1] += FLOOR_Y - v[:, 1].min()
        if np.abs(v).max() > SHAPE_FIT:  # the family's own frame: kept, so the same draws pass as before
            continue
        m = canonical_transform(np.stack([v.min(axis=0), v.max(axis=0)]))
        # Round through float32 so the file and the in-memory shape are identical; check after
        # rounding, since that is what every consumer reads.
        v = (v @ m[:3, :3].T + m[:3, 3]).astype(np.float32).astype(np.float64)
        if _mesh_defect(v, f) is not None:
            continue
        height = float(v[:, 1].max() - v[:, 1].min())
        return Shape(family_name, params, int(seed), draw, v, f, real_height(family_name, seed) / height)
    raise SdfnetError(f"family '{family_name}': no valid shape in {max_draws} draws from seed {seed}")
