"""Throughput of exact ground-truth signed distance: ours against raw libigl and trimesh.

Same meshes and the same query points for every method, in one run:

* a ~20 k-face manifold3d CSG solid (box ∩ sphere − three cylinders, 320 circular segments:
  long fan triangles, like the dataset's CSG shapes) and a 20 k-face icosphere;
* 200 k points drawn by our own sampler (``sample_mesh``: 90 % Gaussian-jittered surface points,
  10 % uniform in the padded bounding cube).

Every rate is points per wall-clock second, median of ``--repeats`` runs; "CPU µs/pt" adds the CPU
time of forked workers, so it shows the work done even when another process steals a core. The
slow methods run on a subset and are extrapolated (the table says so).

    python -m tools.bench.sampling            # ~60 s on 2 cores
    python -m tools.bench.sampling --extras   # also fcpw / warp-lang, if importable

End to end (``--end-to-end``): the user's verb, ``python -m sdfnet sample DIR`` in a fresh process
(start-up, worker pool, mesh reading, checks, surface points and writes included), on 48 copies
of the CSG solid (each shape its own seed), against the ``MeshSDF`` calls alone and raw
``igl.signed_distance`` on the very points the verb stored; rows alternate within each repeat.
``--baseline CHECKOUT`` runs another checkout's verb alternated with this one, and a cProfile
table shows where each serial verb's time goes, stage by stage:

    python -m tools.bench.sampling --end-to-end --baseline /tmp/base   # ~6 min on 2 cores

Markdown on stdout, headed by the provenance line (``tools.bench.provenance``).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import igl
import numpy as np
import trimesh

from sdfnet.config import SampleConfig
from sdfnet.data.dataset import read_manifest
from sdfnet.data.sampling import sample_mesh
from sdfnet.geometry.distance import MeshSDF, auto_workers, mesh_field
from sdfnet.geometry.meshes import check_and_clean
from tools.bench.provenance import header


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


# ---------------------------------------------------------------------------------------------
# End to end: the `sdfnet sample DIR` verb against its own kernel and raw libigl
# ---------------------------------------------------------------------------------------------

ROOT = str(Path(__file__).resolve().parents[2])
"""The repository root: the checkout whose ``sdfnet sample`` verb is "this tree"."""

# Where the serial verb's time goes (cProfile, cumulative): stage -> (file, function) pairs, a
# file being the end of the profiled path. Names of every version (before and after the
# end-to-end work, and the flat package before the stage groups: files.py -> io.py, data.py ->
# data/dataset.py, meshes.py / distance.py -> geometry/), so one table fits a baseline of any.
STAGES = {
    "read mesh file": [("files.py", "load_mesh"), ("data.py", "_read_mesh"),
                       ("io.py", "load_mesh"), ("dataset.py", "_read_mesh")],
    "check + clean": [("sampling.py", "check_and_clean"), ("sampling.py", "clean_arrays"),
                      ("meshes.py", "check_and_clean"), ("meshes.py", "clean_arrays"),
                      ("geometry/meshes.py", "check_and_clean"), ("geometry/meshes.py", "clean_arrays")],
    "sign choice (parts overlap)": [("sampling.py", "bodies_overlap"), ("sampling.py", "_parts_overlap"),
                                    ("distance.py", "bodies_overlap"), ("distance.py", "_parts_overlap"),
                                    ("geometry/distance.py", "bodies_overlap"),
                                    ("geometry/distance.py", "_parts_overlap")],
    "distance set-up (split, tree, normals)": [("sampling.py", "__init__"), ("distance.py", "__init__"),
                                               ("geometry/distance.py", "__init__")],
    "surface sampling": [("sample.py", "sample_surface"), ("sampling.py", "_surface_samples"),
                         ("data/sampling.py", "_surface_samples")],
    "distance queries (the kernel)": [("sampling.py", "__call__"), ("distance.py", "__call__"),
                                      ("geometry/distance.py", "__call__")],
    "write samples": [("sampling.py", "save_samples"), ("data/sampling.py", "save_samples")],
    "manifest read/write": [("data.py", "read_manifest"), ("files.py", "write_json"),
                            ("dataset.py", "read_manifest"), ("io.py", "write_json")],
}
SAMPLE_DATASET = [("data.py", "sample_dataset"), ("dataset.py", "sample_dataset")]
"""Where the serial verb's total is: ``sample_dataset`` of either version."""


def e2e_dataset(root: str, shapes: int) -> str:
    """A dataset of ``shapes`` copies of ``csg_solid()`` (each its own seed, so its own points)."""
    from sdfnet.config import Recipe
    from sdfnet.data.dataset import MESH_HASH, generate_dataset
    from sdfnet.io import read_json, write_json, write_mesh

    out = os.path.join(root, "data")
    generate_dataset(Recipe(families={"shelf": shapes}, test_fraction=0.0), out)  # cheap stand-ins
    m, solid = read_json(os.path.join(out, "dataset.json")), csg_solid()
    for s in m["shapes"]:
        path = os.path.join(out, s["mesh"])
        write_mesh(path, solid.vertices, solid.faces)
        with open(path, "rb") as f:
            s[MESH_HASH] = hashlib.sha256(f.read()).hexdigest()
        s["faces"] = len(solid.faces)
    write_json(os.path.join(out, "dataset.json"), m)
    return out


def _run(root: str, args: list[str], **kw) -> subprocess.CompletedProcess:
    """``python ARGS`` in a fresh process on the sdfnet of checkout ``root``."""
    env = dict(os.environ, PYTHONPATH=root, **kw.pop("env", {}))
    return subprocess.run([sys.executable, *args], cwd=root, env=env, check=True, **kw)


def verb(data: str, workers: int | None, root: str = ROOT) -> tuple[float, float]:
    """(wall s, CPU s) of ``python -m sdfnet sample DATA`` in a fresh process: the user's verb,
    start-up and worker pool included (in-process, this bench's own libigl use would leak into it)."""
    c, t = _cpu(), time.perf_counter()
    _run(root, ["-m", "sdfnet", "sample", data] + ([] if workers is None else ["--workers", str(workers)]),
         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t, _cpu() - c


def kernel_and_raw(data: str) -> tuple[tuple[float, float], tuple[float, float], int, float]:
    """Over every shape's stored points: (wall, CPU) of the ``MeshSDF`` calls alone (set-up
    excluded) and of raw ``igl.signed_distance`` pseudonormal (set-up included, as it must),
    the point count, and the worst |difference| between them."""
    from sdfnet.io import load_mesh

    k, r, n, err = np.zeros(2), np.zeros(2), 0, 0.0
    for s in read_manifest(data)["shapes"]:
        mesh = load_mesh(os.path.join(data, s["mesh"]))
        with np.load(os.path.join(data, "samples", f"{s['id']}.npz")) as z:
            p = z["points"].astype(np.float64)
        field = mesh_field(check_and_clean(mesh)[0])
        w, c, ours = timed(lambda field=field, p=p: field(p), 1)
        k += (w, c)
        v, f = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
        w, c, raw = timed(lambda p=p, v=v, f=f: igl.signed_distance(p, v, f, igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)[0], 1)
        r += (w, c)
        n += len(p)
        err = max(err, float(np.abs(ours - raw).max()))
    return tuple(k), tuple(r), n, err


_PROFILE = """import cProfile, sys
from sdfnet.data.dataset import read_manifest, sample_dataset
data, out = sys.argv[1:]
sample_dataset(data, workers=1, shard=(0, len(read_manifest(data)["shapes"])))  # imports, warm-up
cProfile.run("sample_dataset(data, workers=1)", out)
"""


def stages(data: str, root: str, tmp: str) -> tuple[dict[str, float], float]:
    """Seconds per stage (``STAGES``) of a serial ``sample_dataset`` of checkout ``root`` under
    cProfile after a one-shape warm-up (start-up is measured apart), and its total."""
    import pstats

    out = os.path.join(tmp, "profile.out")
    _run(root, ["-c", _PROFILE, data, out])
    st = pstats.Stats(out).stats  # (file, line, name) -> (calls, prim calls, tottime, cumtime, callers)

    def cum(names):
        # a profiled function counts once, however many of the (file, name) pairs match it
        return sum(v[3] for (file, _, fn), v in st.items()
                   if any(file.endswith(os.sep + f.replace("/", os.sep)) and fn == name for f, name in names))

    return {stage: cum(names) for stage, names in STAGES.items()}, cum(SAMPLE_DATASET)


_STARTUP = """import sys, time
from sdfnet.data.dataset import read_manifest, sample_dataset
data = sys.argv[1]; n = len(read_manifest(data)["shapes"]); t = []
for _ in range(2):
    a = time.perf_counter(); sample_dataset(data, workers=1, shard=(0, n)); t.append(time.perf_counter() - a)
print(t[0] - t[1])
"""


def startup(data: str, root: str) -> float:
    """Seconds a fresh worker-like process (libigl single-threaded) spends before its first shape
    runs at full speed: its first one-shape ``sample_dataset`` minus its second."""
    out = _run(root, ["-c", _STARTUP, data], env={"IGL_NUM_THREADS": "1"}, capture_output=True, text=True)
    return float(out.stdout.split()[-1])


def _profiles(data: str, roots: dict[str, str], tmp: str, repeats: int) -> dict:
    """Per checkout: median seconds per stage and median total of ``stages``, alternated."""
    runs: dict[str, list] = {tag: [] for tag in roots}
    for _ in range(repeats):
        for tag, root in roots.items():
            runs[tag].append(stages(data, root, tmp))
    return {tag: ({k: float(np.median([st[k] for st, _ in r])) for k in STAGES},
                  float(np.median([total for _, total in r]))) for tag, r in runs.items()}


def _measure(data: str, roots: dict[str, str], workers: int | None, repeats: int) -> dict:
    """Median (wall, CPU) of every row, each repeat alternating all of them on the same dataset."""
    rows: dict[str, list] = {}
    for _ in range(repeats):
        for tag, root in roots.items():
            rows.setdefault(f"verb {tag}", []).append(verb(data, workers, root))
        k, r, n, err = kernel_and_raw(data)
        rows.setdefault("kernel", []).append(k)
        rows.setdefault("raw", []).append(r)
        for tag, root in roots.items():
            rows.setdefault(f"verb 1 {tag}", []).append(verb(data, 1, root))
    med = {key: tuple(np.median(np.array(v), axis=0)) for key, v in rows.items()}
    return {"med": med, "n": n, "err": err}


def end_to_end(a) -> None:
    """Print verb vs kernel vs raw libigl rates on one dataset (and a baseline checkout's verb),
    alternated per repeat, and where each verb's time goes."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load0, t0 = os.getloadavg()[0], time.perf_counter()
    roots = ({"baseline": os.path.abspath(a.baseline)} if a.baseline else {}) | {"this tree": ROOT}
    with tempfile.TemporaryDirectory() as tmp:
        data = a.dataset or e2e_dataset(tmp, a.shapes)
        verb(data, 1)  # warm the file cache and write the samples the kernel rows read
        m = _measure(data, roots, a.workers, a.repeats)
        prof = _profiles(data, roots, tmp, a.repeats)
        start = {tag: startup(data, root) for tag, root in roots.items()}
        shapes = len(read_manifest(data)["shapes"])
    load1 = os.getloadavg()[0]
    print(f"\n{header()}")  # after the timings and the load: it imports torch, which the rows never load
    print(f"\n{cores} cores, load average {load0:.1f} at start, {load1:.1f} at end; "
          f"{m['n']:,} points over {shapes} shapes; median of {a.repeats}, rows alternated\n")
    _print_rates(m, roots, "all cores" if a.workers is None else f"--workers {a.workers}")
    print(f"\nserial verb (`sample_dataset(workers=1)`) under cProfile, ms per shape, median of {a.repeats}:\n")
    _print_stages(prof, start, shapes)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


def _print_rates(m: dict, roots: dict[str, str], every: str) -> None:
    n, med = m["n"], m["med"]
    rate = {key: n / w for key, (w, _) in med.items()}
    names = {f"verb {t}": f"{t}: `sdfnet sample DIR` ({every})" for t in roots}
    names |= {f"verb 1 {t}": f"{t}: `sdfnet sample DIR --workers 1`" for t in roots}
    names |= {"kernel": "MeshSDF call alone (set-up excluded; libigl threads)",
              "raw": "raw igl.signed_distance pseudonormal (libigl threads)"}
    print("| what | points/s | CPU µs/pt | / raw libigl | / kernel |\n|---|---|---|---|---|")
    for key, name in names.items():
        print(f"| {name} | {rate[key]:,.0f} | {med[key][1] / n * 1e6:.2f} | "
              f"{rate[key] / rate['raw']:.2f}x | {rate[key] / rate['kernel']:.2f}x |")
    print(f"\nmax |MeshSDF - raw libigl| = {m['err']:.1e}; the verb also draws and stores "
          f"{SampleConfig().surface_points // 1000} k surface points per shape.")


def _print_stages(prof: dict, start: dict, shapes: int) -> None:
    print("| stage | " + " | ".join(prof) + " |\n" + "|---" * (1 + len(prof)) + "|")
    for stage in list(STAGES) + ["rest (point arithmetic, pool, ...)", "total"]:
        cells = []
        for st, total in prof.values():
            v = total if stage == "total" else st.get(stage, total - sum(st.values()))
            cells.append(f"{v / shapes * 1e3:.1f} ({v / total:.0%})")
        print(f"| {stage} | " + " | ".join(cells) + " |")
    print("| fresh-process start-up (s, once per worker) | " + " | ".join(f"{s:.2f}" for s in start.values()) + " |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.sampling", description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--trimesh-points", type=int, default=2000)
    ap.add_argument("--fwn-points", type=int, default=20_000)
    ap.add_argument("--extras", action="store_true", help="also fcpw and warp-lang when importable")
    ap.add_argument("--end-to-end", action="store_true",
                    help="the `sdfnet sample DIR` verb vs its MeshSDF kernel vs raw libigl, and its stages")
    ap.add_argument("--shapes", type=int, default=48, help="end to end: copies of the CSG solid (default 48)")
    ap.add_argument("--dataset", help="end to end: a generated dataset directory to use instead (it is resampled)")
    ap.add_argument("--workers", type=int, default=None, help="end to end: the verb's --workers (default: all cores)")
    ap.add_argument("--baseline", help="end to end: another checkout of sdfnet whose verb runs alternated with this one")
    a = ap.parse_args(argv)
    if a.end_to_end:
        end_to_end(a)
        return 0
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    meshes = {"CSG solid": csg_solid(), "sphere": trimesh.creation.icosphere(5, 0.8)}
    res = {k: bench_mesh(m, a.points, a.repeats, a.trimesh_points, a.fwn_points, a.extras) for k, m in meshes.items()}
    names = [k for k in res["CSG solid"] if not k.startswith("_")]
    for r in res.values():
        names += [k for k in r if k not in names and not k.startswith("_")]
    head = " | ".join(f"{k} ({len(m.faces) / 1000:.1f} k faces) pts/s | CPU µs/pt" for k, m in meshes.items())
    load1 = os.getloadavg()[0]
    print(f"\n{header()}")  # after the timings and the load: it imports torch, which the rows never load
    print(f"\n{cores} cores, load average {load0:.1f} at start, {load1:.1f} at end; "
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
