"""Scene sets: several of the families' objects on one floor, for the object-level map.

Layout of a scene set directory::

    DIR/scenes.json               manifest: recipe, versions, one entry per scene
    DIR/<id>/scene.ply            every object, scene frame (metres, +y up, the floor at y = 0)
    DIR/<id>/scene.json           the objects (family, seed, parameters, pose, mesh) and a viewpoint
    DIR/<id>/objects/<k>.ply      object k alone, scene frame

An object's ``transform`` (4x4, row-major, column vectors) maps its shape from the dataset frame,
where ``shapes.make_shape`` builds it, into the scene: ``c = scale * R_yaw(yaw) m + shift``, the
convention of ``pose.Pose``, so a reconstruction's ``objects.json`` compares with the truth
directly. Objects never interpenetrate: every pair whose boxes meet has a manifold3d intersection
volume of 0, and objects on the floor keep ``SceneRecipe.gap`` apart (manifold3d ``min_gap``).
"""

from __future__ import annotations

import dataclasses
import zlib
from pathlib import Path
from typing import Callable

import numpy as np

from sdfnet.config import ON_TOP_FAMILIES, SUPPORT_FAMILIES, SceneRecipe, config_from_dict, read_toml
from sdfnet.errors import SdfnetError
from sdfnet.io import read_json, versions, write_json, write_mesh
from sdfnet.frame import FLOOR_Y, yaw_matrix
from sdfnet.geometry.meshes import concatenate_meshes
from sdfnet.shapes import family, make_shape, shape_seed

SCENES_MANIFEST = "scenes.json"
SCENE_FILE, SCENE_MESH, OBJECTS_DIR = "scene.json", "scene.ply", "objects"
OBJECTS_FILE = "objects.json"
"""A reconstructed scene map's file (``pipelines.scene.write_scene_map``), read like ``scene.json``."""


def scene_file(path: str | Path) -> Path | None:
    """The scene file ``path`` names: itself (a ``scene.json`` or ``objects.json``), or the one
    in the folder ``path``; None when it names neither."""
    path = Path(path)
    if path.is_dir():
        for name in (OBJECTS_FILE, SCENE_FILE):
            if (path / name).is_file():
                return path / name
        return None
    return path if path.name in (OBJECTS_FILE, SCENE_FILE) else None

PLACE_TRIES = 200
"""Random positions tried per object before the scene is refused as too crowded for its floor."""

TOP_LIFT = 1e-4
"""An object on a top stands this far (metres) above it: coplanar contact faces make the
intersection test's volume depend on rounding; 0.1 mm is far below any scan's resolution."""

TOP_FLATNESS = 0.003
"""A top is flat under an object when every ray down through the object's footprint first meets
the support within 3 mm of the support's highest point."""

VIEW_ELEVATION_DEG, VIEW_DISTANCE = (25.0, 45.0), 2.4
"""A scene's suggested viewpoint: 25-45 degrees above the floor, 2.4 bounding radii from the
scene's centre (the scanner's field of view then just holds the scene's bounding sphere)."""


def load_scene_recipe(path: str | Path, raw: dict | None = None) -> SceneRecipe:
    """Read a scene recipe TOML (``datasets/scenes.toml``): ``scenes = N``, ``[families]`` name =
    weight, optional ``[metres]``; unknown keys and families are one-line errors."""
    path = Path(path)
    raw = read_toml(path) if raw is None else raw
    for name in {**raw.get("families", {}), **raw.get("metres", {})}:
        family(name)
    raw.setdefault("name", path.stem)
    return config_from_dict(SceneRecipe, raw, str(path))


@dataclasses.dataclass
class SceneObject:
    """One placed object: its shape (``family``, ``seed``, ``params``), the pose ``scale``,
    ``yaw`` (radians), ``shift (3,)`` from the dataset frame, and its mesh in the scene frame
    (``vertices (v, 3)`` metres, ``faces (f, 3)``); ``on``: the index of the object it stands on."""
    family: str
    seed: int
    params: dict
    scale: float
    yaw: float
    shift: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    on: int | None = None

    def transform(self) -> np.ndarray:
        """``(4, 4)`` dataset frame -> scene frame."""
        m = np.eye(4)
        m[:3, :3] = self.scale * yaw_matrix(self.yaw)
        m[:3, 3] = self.shift
        return m

    def entry(self, k: int) -> dict:
        lo, hi = self.vertices.min(0), self.vertices.max(0)
        return {"id": k, "family": self.family, "seed": self.seed, "params": self.params, "scale": self.scale,
                "yaw_deg": float(np.degrees(self.yaw)), "transform": self.transform().tolist(),
                "centre": ((lo + hi) / 2).tolist(), "size": (hi - lo).tolist(), "on": self.on,
                "mesh": f"{OBJECTS_DIR}/{k}.ply"}


def _manifold(v: np.ndarray, f: np.ndarray):
    import manifold3d

    return manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.asarray(v, np.float32),
                                               tri_verts=np.asarray(f, np.uint32)))


class _Placed:
    """The objects placed so far, with their solids, boxes and footprint circles."""

    def __init__(self):
        self.objects: list[SceneObject] = []
        self.solids, self.boxes, self.circles = [], [], []

    def add(self, obj: SceneObject, solid, circle) -> None:
        self.objects.append(obj)
        self.solids.append(solid)
        self.boxes.append((obj.vertices.min(0), obj.vertices.max(0)))
        self.circles.append(circle)

    def fits(self, solid, box, circle, gap: float, below: int | None = None) -> bool:
        """Whether a solid with ``box`` (lo, hi) and footprint ``circle`` (x, z, r) keeps ``gap``
        from every object (its support ``below`` only must not intersect it)."""
        for j, (other, (lo, hi), (x, z, r)) in enumerate(zip(self.solids, self.boxes, self.circles)):
            clear = gap if j != below else 0.0
            if np.hypot(circle[0] - x, circle[1] - z) >= circle[2] + r + clear:
                continue  # footprints apart: no test needed
            if (box[0] > hi + clear).any() or (box[1] < lo - clear).any():
                continue
            if (solid ^ other).volume() > 0.0:
                return False
            if clear > 0 and solid.min_gap(other, clear) < clear:
                return False
        return True


def pose_shape(shape, scale: float, yaw: float, at_xz: np.ndarray, base_y: float) -> SceneObject:
    """``shape`` (dataset frame) scaled, turned and moved so that its footprint box's centre lands
    at ``at_xz (2,)`` and its base at height ``base_y``."""
    v = shape.vertices
    lo, hi = v.min(0), v.max(0)
    anchor = np.array([(lo[0] + hi[0]) / 2, FLOOR_Y, (lo[2] + hi[2]) / 2])
    rot = scale * yaw_matrix(yaw)
    shift = np.array([at_xz[0], base_y, at_xz[1]]) - rot @ anchor
    return SceneObject(shape.family, shape.seed, shape.params, scale, yaw, shift, v @ rot.T + shift, shape.faces)


def _circle(obj: SceneObject, at_xz: np.ndarray) -> tuple[float, float, float]:
    r = float(np.linalg.norm(obj.vertices[:, [0, 2]] - at_xz, axis=1).max())
    return float(at_xz[0]), float(at_xz[1]), r


def _flat_top_at(support_solid, support: SceneObject, footprint: np.ndarray) -> bool:
    """Whether every ray down through ``footprint (m, 2)`` (xz) first meets ``support`` within
    ``TOP_FLATNESS`` of its highest point."""
    top = float(support.vertices[:, 1].max())
    for x, z in footprint:
        hits = support_solid.ray_cast((float(x), top + 1.0, float(z)), (float(x), top - 1.0, float(z)))
        if not hits or top - float(hits[0].position[1]) > TOP_FLATNESS:
            return False
    return True


def _footprint(obj: SceneObject) -> np.ndarray:
    """``(9, 2)`` xz points under ``obj``: its footprint box's corners, edge midpoints and centre."""
    lo, hi = obj.vertices[:, [0, 2]].min(0), obj.vertices[:, [0, 2]].max(0)
    xs, zs = np.linspace(lo[0], hi[0], 3), np.linspace(lo[1], hi[1], 3)
    return np.stack(np.meshgrid(xs, zs), -1).reshape(-1, 2)


def _on_a_top(shape, scale: float, yaw: float, placed: _Placed, rng) -> tuple[SceneObject, object, tuple, int] | None:
    """``shape`` placed on a free flat top of an object of ``SUPPORT_FAMILIES`` already placed
    (tried in a random order, ``PLACE_TRIES // 10`` places each), or None."""
    for j in rng.permutation(len(placed.objects)):
        support = placed.objects[j]
        if support.on is not None or support.family not in SUPPORT_FAMILIES:
            continue
        lo, hi = placed.boxes[j]
        for _ in range(PLACE_TRIES // 10):
            at = rng.uniform(lo[[0, 2]], hi[[0, 2]])
            obj = pose_shape(shape, scale, yaw, at, float(hi[1]) + TOP_LIFT)
            if not _flat_top_at(placed.solids[j], support, _footprint(obj)):
                continue
            solid, circle = _manifold(obj.vertices, obj.faces), _circle(obj, at)
            if placed.fits(solid, (obj.vertices.min(0), obj.vertices.max(0)), circle, 0.0, below=int(j)):
                obj.on = int(j)
                return obj, solid, circle, int(j)
    return None


def _on_the_floor(shape, scale: float, yaw: float, placed: _Placed, recipe: SceneRecipe, rng, where: str):
    for _ in range(PLACE_TRIES):
        at = rng.uniform(-recipe.floor_half, recipe.floor_half, 2)
        obj = pose_shape(shape, scale, yaw, at, 0.0)
        solid, circle = _manifold(obj.vertices, obj.faces), _circle(obj, at)
        if placed.fits(solid, (obj.vertices.min(0), obj.vertices.max(0)), circle, recipe.gap):
            return obj, solid, circle
    raise SdfnetError(f"{where}: no room for another {shape.family} after {PLACE_TRIES} tries on a floor of half-side "
                      f"{recipe.floor_half:g} m: raise floor_half or lower max_objects")


def scene_seed(recipe: SceneRecipe, index: int) -> int:
    """The seed of scene ``index``: a stable function of (recipe seed, index)."""
    return (int(recipe.seed) * 1_000_003 + zlib.crc32(b"scene") + int(index)) % 2**31


@dataclasses.dataclass
class Scene:
    """A generated scene: its ``objects`` and a suggested ``viewpoint (3,)`` (metres)."""
    id: str
    seed: int
    objects: list[SceneObject]
    viewpoint: np.ndarray

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """``(vertices, faces)`` of every object in one mesh (objects stay separate solids)."""
        return concatenate_meshes(self.objects)


def scene_viewpoint(vertices: np.ndarray, rng) -> np.ndarray:
    """A viewpoint ``(3,)`` looking at a scene of ``vertices (v, 3)`` from a random azimuth at
    ``VIEW_ELEVATION_DEG``, ``VIEW_DISTANCE`` bounding radii from its centre."""
    lo, hi = (vertices.min(0), vertices.max(0)) if len(vertices) else (-np.ones(3), np.ones(3))
    centre, radius = (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 0.1)
    az, el = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(*VIEW_ELEVATION_DEG))
    d = np.array([np.cos(el) * np.cos(az), np.sin(el), np.cos(el) * np.sin(az)])
    return centre + VIEW_DISTANCE * radius * d


def make_scene(recipe: SceneRecipe, index: int) -> Scene:
    """Scene ``index`` of ``recipe``: the object count, families, shapes, yaws and places all drawn
    from ``scene_seed``; the objects that may stand on tops placed last, so that they find them."""
    seed = scene_seed(recipe, index)
    rng = np.random.default_rng(seed)
    sid = f"scene_{index:03d}"
    names = list(recipe.families)
    weights = np.array([recipe.families[n] for n in names], dtype=np.float64)
    k = int(rng.integers(recipe.min_objects, recipe.max_objects + 1))
    fams = [names[i] for i in rng.choice(len(names), size=k, p=weights / weights.sum())]
    shapes = [make_shape(f, shape_seed(seed, f, i), recipe.segments, stretch=recipe.stretch) for i, f in enumerate(fams)]
    order = sorted(range(k), key=lambda i: (fams[i] in ON_TOP_FAMILIES, i))
    placed = _Placed()
    for i in order:
        scale, yaw = recipe.object_metres(fams[i], shapes[i].metres_per_unit), float(rng.uniform(0, 2 * np.pi))
        on_top = fams[i] in ON_TOP_FAMILIES and rng.random() < recipe.on_top
        found = _on_a_top(shapes[i], scale, yaw, placed, rng) if on_top else None
        if found is not None:
            placed.add(*found[:3])
        else:
            placed.add(*_on_the_floor(shapes[i], scale, yaw, placed, recipe, rng, sid))
    scene = Scene(sid, seed, placed.objects, np.zeros(3))
    scene.viewpoint = scene_viewpoint(scene.mesh()[0], rng)
    return scene


def write_scene(scene: Scene, out: str | Path, recipe: SceneRecipe | None = None) -> dict:
    """Write ``scene`` into ``out/<id>/`` (``scene.ply``, ``objects/<k>.ply``, ``scene.json``,
    written last); returns the scene's JSON dict."""
    d = Path(out) / scene.id
    (d / OBJECTS_DIR).mkdir(parents=True, exist_ok=True)
    for stale in (d / OBJECTS_DIR).glob("*.ply"):  # a scene regenerated with fewer objects
        if not (stale.stem.isdigit() and int(stale.stem) < len(scene.objects)):
            stale.unlink()
    for k, obj in enumerate(scene.objects):
        write_mesh(d / OBJECTS_DIR / f"{k}.ply", obj.vertices, obj.faces)
    v, f = scene.mesh()
    if len(f):
        write_mesh(d / SCENE_MESH, v, f)
    doc = {"format": "sdfnet-scene/1", "id": scene.id, "seed": scene.seed,
           "frame": {"up": "+y", "floor_y": 0.0, "units": "metres"},
           "mesh": SCENE_MESH if len(f) else None, "viewpoint": scene.viewpoint.tolist(),
           "objects": [o.entry(k) for k, o in enumerate(scene.objects)],
           "recipe": None if recipe is None else dataclasses.asdict(recipe), "versions": versions()}
    write_json(d / SCENE_FILE, doc)
    return doc


def generate_scenes(recipe: SceneRecipe, out: str | Path, progress: Callable | None = None) -> dict:
    """Build and write every scene of ``recipe`` into ``out`` and the manifest ``scenes.json``
    (written last); returns the manifest."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    entries = []
    for i in range(recipe.scenes):
        doc = write_scene(make_scene(recipe, i), out, recipe)
        entries.append({"id": doc["id"], "json": f"{doc['id']}/{SCENE_FILE}", "objects": len(doc["objects"]),
                        "families": [o["family"] for o in doc["objects"]]})
        if progress:
            progress(i + 1, recipe.scenes, doc["id"])
    manifest = {"format": "sdfnet-scenes/1", "recipe": dataclasses.asdict(recipe), "versions": versions(),
                "scenes": entries}
    write_json(out / SCENES_MANIFEST, manifest)
    return manifest


def scene_viewpoint_of(doc: dict, path: str | Path) -> np.ndarray:
    """The ``viewpoint (3,)`` a scene file ``doc`` (read from ``path``) suggests, checked."""
    vp = doc.get("viewpoint")
    ok = isinstance(vp, list) and len(vp) == 3 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                        for x in vp)
    if not ok or not np.isfinite(np.asarray(vp, dtype=np.float64)).all():
        raise SdfnetError(f"{path}: 'viewpoint' must be a list of 3 finite numbers, got {vp!r}; pass --viewpoint")
    return np.asarray(vp, dtype=np.float64)


def read_scene(path: str | Path) -> dict:
    """A scene's JSON (``scene.json``, or a reconstruction's ``objects.json``), checked: an
    ``objects`` list whose entries name a ``mesh`` (relative to the file) and a 4x4 ``transform``."""
    path = Path(path)
    doc = read_json(path)
    objs = doc.get("objects") if isinstance(doc, dict) else None
    if not isinstance(objs, list):
        raise SdfnetError(f"{path}: not a scene file (no 'objects' list)")
    for k, o in enumerate(objs):
        if not isinstance(o, dict) or not isinstance(o.get("mesh"), str):
            raise SdfnetError(f"{path}: object {k} has no 'mesh' path")
        t = np.asarray(o.get("transform", np.eye(4)), dtype=object)
        if t.shape != (4, 4):
            raise SdfnetError(f"{path}: object {k}'s 'transform' must be 4x4 (row-major)")
    return doc
