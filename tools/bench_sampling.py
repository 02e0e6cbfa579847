"""Throughput of exact ground-truth signed distance: ours against raw libigl and trimesh.

Same meshes and the same query points for every method, in one run:

* a ~20 k-face manifold3d CSG solid (box ∩ sphere − three cylinders, 320 circular segments:
  long fan triangles, like the dataset's CSG shapes) and a 20 k-face icosphere;
* 200 k points drawn by our own sampler (``sample_mesh``: 90 % Gaussian-jittered surface points,
  10 % uniform in the padded bounding cube).

Every rate is points per wall-clock second, median of ``--repeats`` runs; "CPU µs/pt" adds the CPU
time of forked workers, so it shows the work done even when another process steals a core. The
slow methods run on a subset and are extrapolated (the table says so).

    python tools/bench_sampling.py            # ~60 s on 2 cores
    python tools/bench_sampling.py --extras   # also fcpw / warp-lang, if importable
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import igl  # noqa: E402
import trimesh  # noqa: E402

from sdfnet.config import SampleConfig  # noqa: E402
from sdfnet.sampling import MeshSDF, auto_workers, check_and_clean, mesh_field, sample_mesh  # noqa: E402


def csg_solid(segments: int = 320) -> trimesh.Trimesh:
    """Box ∩ sphere − three axis cylinders; 320 segments give ~20.9 k faces."""
    import manifold3d as m

    M = m.Manifold
    cyl = [M.cylinder(2, 0.35, -1, segments, center=True).rotate(r) for r in [(0, 0, 0), (90, 0, 0), (0, 90, 0)]]
    s = ((M.cube((1.2, 1.2, 1.2), center=True) ^ M.sphere(0.8, segments)) - M.batch_boolean(cyl, m.OpType.Add)).to_mesh()
    return trimesh.Trimesh(np.asarray(s.vert_properties[:, :3], np.float64), np.asarray(s.tri_verts, np.int64), process=False)


def _cpu() -> float:
    """CPU seconds of this process plus its reaped children (the forked workers)."""
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + c.ru_utime + c.ru_stime


def timed(fn, repeats: int):
    """``(median wall s, median CPU s, last result)`` of ``fn()`` over ``repeats`` runs."""
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        c, t = _cpu(), time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t)
        cpus.append(_cpu() - c)
    return float(np.median(walls)), float(np.median(cpus)), out


def _extras(mesh: trimesh.Trimesh, p: np.ndarray, ref: np.ndarray) -> dict:
    """Optional float32 libraries (not dependencies): closest-point rate and worst error."""
    rows = {}
    try:
        import fcpw

        sc = fcpw.scene_3D()
        sc.set_object_count(1)
        sc.set_object_vertices(np.asfortranarray(mesh.vertices, np.float32), 0)
        sc.set_object_triangles(np.asfortranarray(mesh.faces, np.int32), 0)
        sc.build(fcpw.aggregate_type.bvh_surface_area, True)
        q = np.asfortranarray(p, np.float32)

        def run():
            it = fcpw.interaction_3D_list()
            sc.find_closest_points(q, np.full(len(q), np.inf, np.float32), it)
            return np.array([x.d for x in it])

        w, c, d = timed(run, 1)
        rows["fcpw 1.x closest point, float32, unsigned"] = (w, c, len(p), f"max err {np.abs(d - np.abs(ref)).max():.1e}")
    except ImportError:
        pass
    try:
        import warp as wp

        wp.config.quiet = True
        wp.init()

        @wp.kernel
        def query(mesh_id: wp.uint64, pts: wp.array(dtype=wp.vec3), out: wp.array(dtype=float)):
            i = wp.tid()
            r = wp.mesh_query_point_sign_winding_number(mesh_id, pts[i], 1.0e6)
            if r.result:
                out[i] = r.sign * wp.length(pts[i] - wp.mesh_eval_position(mesh_id, r.face, r.u, r.v))

        wm = wp.Mesh(points=wp.array(mesh.vertices.astype(np.float32), dtype=wp.vec3, device="cpu"),
                     indices=wp.array(mesh.faces.astype(np.int32).reshape(-1), dtype=int, device="cpu"))
        pw = wp.array(p.astype(np.float32), dtype=wp.vec3, device="cpu")
        out = wp.zeros(len(p), dtype=float, device="cpu")
        wp.launch(query, dim=len(p), inputs=[wm.id, pw, out], device="cpu")  # compile once

        def run():
            wp.launch(query, dim=len(p), inputs=[wm.id, pw, out], device="cpu")
            wp.synchronize()
            return out.numpy()

        w, c, d = timed(run, 1)
        rows["warp-lang CPU, float32, winding sign"] = (w, c, len(p), f"max err {np.abs(d - ref).max():.1e}")
    except ImportError:
        pass
    return rows


def bench_mesh(mesh: trimesh.Trimesh, n: int, repeats: int, n_trimesh: int, n_fwn: int, extras: bool) -> dict:
    """Rows ``name -> (wall s, CPU s, points, note)`` for one mesh."""
    rows = {}
    cfg = SampleConfig(points=n)
    w, c, s = timed(lambda: sample_mesh(mesh, cfg, seed=0, workers=auto_workers(n)), repeats)
    rows["sdfnet sample_mesh end to end (auto workers)"] = (w, c, n, f"+{cfg.surface_points // 1000} k surface pts")
    w, c, _ = timed(lambda: sample_mesh(mesh, cfg, seed=0), repeats)
    rows["sdfnet sample_mesh end to end, 1 process"] = (w, c, n, "default")
    p = s["points"].astype(np.float64)
    v, f = np.ascontiguousarray(mesh.vertices, np.float64), np.ascontiguousarray(mesh.faces, np.int64)

    t0 = time.perf_counter()
    field = mesh_field(check_and_clean(mesh)[0], "auto")
    setup = time.perf_counter() - t0
    two = MeshSDF(v, f, workers=2)
    w, c, ours = timed(lambda: two(p), repeats)
    rows["sdfnet MeshSDF call, 2 processes"] = (w, c, n, f"field set-up {setup * 1e3:.0f} ms, once per mesh")
    w, c, ours1 = timed(lambda: field(p), repeats)
    rows["sdfnet MeshSDF call, 1 process"] = (w, c, n, f"sign: {field.sign}; {len(field._tf)} tree faces")
    plain = MeshSDF(v, f, split=None)
    w, c, _ = timed(lambda: plain(p), repeats)
    rows["  ablation: 1 process, no long-triangle split"] = (w, c, n, "Z-order only")

    w, c, raw = timed(lambda: igl.signed_distance(p, v, f, igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)[0], repeats)
    rows["libigl signed_distance, pseudonormal (raw)"] = (w, c, n, "")
    err = max(np.abs(ours - raw).max(), np.abs(ours1 - raw).max())
    w, c, _ = timed(lambda: igl.signed_distance(p, v, f, igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL, -0.1, 0.1)[0], repeats)
    rows["libigl pseudonormal bounded to abs(d) ≤ 0.1"] = (w, c, n, "NaN beyond 0.1: a ceiling for truncation")
    # random subsets, so they hold near and uniform points in the sampler's proportions
    perm = np.random.default_rng(1).permutation(n)
    sub = p[perm[:n_fwn]]
    w, c, _ = timed(lambda: igl.fast_winding_number(v, f, sub), 1)
    rows["libigl fast_winding_number (sign only)"] = (w, c, n_fwn, f"{n_fwn // 1000} k subset, extrapolated")
    try:
        import rtree  # noqa: F401  (trimesh.proximity needs it)

        sub = perm[:n_trimesh]
        w, c, tm = timed(lambda: trimesh.proximity.signed_distance(mesh, p[sub]), 1)
        # trimesh is positive inside
        rows["trimesh.proximity.signed_distance"] = (w, c, n_trimesh, f"{n_trimesh} subset, extrapolated; "
                                                     f"max diff {np.abs(-tm - raw[sub]).max():.1e}")
    except ImportError:
        rows["trimesh.proximity.signed_distance"] = (np.nan, np.nan, 1, "needs rtree (not installed)")
    if extras:
        rows.update(_extras(mesh, p, raw))
    rows["_err"] = err
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--trimesh-points", type=int, default=2000)
    ap.add_argument("--fwn-points", type=int, default=20_000)
    ap.add_argument("--extras", action="store_true", help="also fcpw and warp-lang when importable")
    a = ap.parse_args()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    meshes = {"CSG solid": csg_solid(), "sphere": trimesh.creation.icosphere(5, 0.8)}
    res = {k: bench_mesh(m, a.points, a.repeats, a.trimesh_points, a.fwn_points, a.extras) for k, m in meshes.items()}
    names = [k for k in res["CSG solid"] if not k.startswith("_")]
    for r in res.values():
        names += [k for k in r if k not in names and not k.startswith("_")]
    head = " | ".join(f"{k} ({len(m.faces) / 1000:.1f} k faces) pts/s | CPU µs/pt" for k, m in meshes.items())
    print(f"\n{cores} cores, load average {load0:.1f} at start, {os.getloadavg()[0]:.1f} at end; "
          f"{a.points // 1000} k sampler points; median of {a.repeats}\n")
    print(f"| method | {head} | note |")
    print("|---" * (2 + 2 * len(meshes)) + "|")
    for name in names:
        cells, note = [], ""
        for r in res.values():
            w, c, n, nt = r.get(name, (np.nan, np.nan, 1, ""))
            cells += [f"{n / w:,.0f}" if np.isfinite(w) else "–", f"{c / n * 1e6:.1f}" if np.isfinite(c) else "–"]
            note = note or nt
        print(f"| {name} | " + " | ".join(cells) + f" | {note} |")
    print()
    for k, r in res.items():
        rate = {name: r[name][2] / r[name][0] for name in r if not name.startswith("_")}
        ours = max(rate["sdfnet MeshSDF call, 2 processes"], rate["sdfnet MeshSDF call, 1 process"])
        e2e = rate["sdfnet sample_mesh end to end (auto workers)"]
        raw = rate["libigl signed_distance, pseudonormal (raw)"]
        tm = rate["trimesh.proximity.signed_distance"]
        print(f"{k}: MeshSDF / raw libigl = {ours / raw:.2f}x (1 process {rate['sdfnet MeshSDF call, 1 process'] / raw:.2f}x), "
              f"sample_mesh / raw libigl = {e2e / raw:.2f}x, MeshSDF / trimesh = "
              + (f"{ours / tm:,.0f}x" if np.isfinite(tm) else "n/a")
              + f"; max |MeshSDF - raw libigl| = {r['_err']:.1e}")
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
