"""Classical surface reconstruction baselines on the same clouds (pymeshlab): screened Poisson
and ball pivoting, with normals estimated from the cloud and oriented toward the viewpoint."""

from __future__ import annotations

import time

import numpy as np

from sdfnet.errors import SdfnetError
from sdfnet.fit.constraints import estimate_normals

METHODS = ("poisson", "ball_pivoting")


def reconstruct_classical(cloud: np.ndarray, viewpoint: np.ndarray, method: str = "poisson",
                          depth: int = 8, k: int = 10) -> tuple[np.ndarray, np.ndarray, float]:
    """Mesh a cloud ``(n, 3)`` with a classical method. Returns ``(vertices (v, 3), faces (f, 3),
    seconds)``.

    ``poisson``: screened Poisson (depth ``depth``, preclean) — watertight, so it closes the
    unseen back with a smooth guess; ``ball_pivoting``: interpolates the seen part only.
    """
    import pymeshlab

    if method not in METHODS:  # before estimating normals: refuse before the work
        raise SdfnetError(f"unknown baseline '{method}' (use one of {', '.join(METHODS)})")
    t0 = time.perf_counter()
    normals = estimate_normals(cloud, viewpoint, k)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(cloud, np.float64), v_normals_matrix=normals))
    if method == "poisson":
        ms.generate_surface_reconstruction_screened_poisson(depth=depth, preclean=True)
    else:
        ms.generate_surface_reconstruction_ball_pivoting()
    m = ms.current_mesh()
    return m.vertex_matrix().copy(), m.face_matrix().astype(np.int64), time.perf_counter() - t0
