"""Scenes (issue 15): scene recipes, the segmentation of a scene capture into objects, the
object-level map (``reconstruct --scene``), its evaluation and its view; the issue's hard cases."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import trimesh

from sdfnet.config import CaptureConfig, ScanConfig, SceneRecipe
from sdfnet.geometry.distance import MeshSDF
from sdfnet.sensing.scan import scan_depth
from sdfnet.data.scenes import TOP_LIFT, Scene, generate_scenes, make_scene, pose_shape, yaw_matrix
from sdfnet.sensing.segment import observe_scene
from sdfnet.shapes import family, make_shape, shape_seed

SEGMENTS = 16
"""Coarse tessellation: these tests are about placement and segmentation, not detail."""


def _recipe(**kw) -> SceneRecipe:
    base = dict(families={"chair": 1, "table": 2, "mug": 1, "cabinet": 1}, scenes=3, min_objects=3, max_objects=5,
                seed=4, segments=SEGMENTS, floor_half=1.5, gap=0.15, on_top=1.0)
    return SceneRecipe(**{**base, **kw})


def _place(family: str, seed: int, at, base: float = 0.0, yaw: float = 0.0, scale: float | None = None):
    shape = make_shape(family, shape_seed(seed, family, 0), SEGMENTS)
    return pose_shape(shape, shape.metres_per_unit if scale is None else scale, yaw, np.asarray(at, float), base)


def _scene(objects, eye) -> Scene:
    return Scene("test", 0, list(objects), np.asarray(eye, float))


def _capture(scene: Scene, width: int = 320, height: int = 240, fov: float = 0.0):
    v, f = scene.mesh()
    return scan_depth(trimesh.Trimesh(v, f, process=False), scene.viewpoint,
                      ScanConfig(floor=True, width=width, height=height, fov=fov))


def _owner(points: np.ndarray, objects) -> np.ndarray:
    """Index of the object each point lies on (nearest surface)."""
    d = np.stack([np.abs(MeshSDF(o.vertices, o.faces)(points)) for o in objects], 1)
    return d.argmin(1)


def test_scene_recipe_is_reproducible_and_objects_never_interpenetrate(tmp_path):
    """Same recipe, byte-identical files; every pair of objects has a manifold3d intersection
    volume of 0, objects on the floor keep the recipe's gap, objects on a top stand on it, and
    each object's transform maps its dataset-frame shape onto its mesh."""
    from sdfnet.data.scenes import _manifold

    recipe = _recipe()
    a, b = generate_scenes(recipe, tmp_path / "a"), generate_scenes(recipe, tmp_path / "b")
    assert a["scenes"] == b["scenes"]
    on_top = 0
    for entry in a["scenes"]:
        for name in ("scene.ply", "scene.json"):
            ta, tb = (tmp_path / d / entry["id"] / name for d in ("a", "b"))
            if name == "scene.json":
                assert json.loads(ta.read_text())["objects"] == json.loads(tb.read_text())["objects"]
            else:
                assert ta.read_bytes() == tb.read_bytes()
        scene = make_scene(recipe, int(entry["id"].split("_")[1]))
        assert recipe.min_objects <= len(scene.objects) <= recipe.max_objects
        solids = [_manifold(o.vertices, o.faces) for o in scene.objects]
        for i in range(len(solids)):
            for j in range(i):
                assert (solids[i] ^ solids[j]).volume() == 0.0
                oi, oj = scene.objects[i], scene.objects[j]
                if oi.on is None and oj.on is None:
                    assert solids[i].min_gap(solids[j], recipe.gap) >= recipe.gap - 1e-9
        for o in scene.objects:
            shape = make_shape(o.family, o.seed, SEGMENTS)
            moved = shape.vertices @ o.transform()[:3, :3].T + o.transform()[:3, 3]
            np.testing.assert_allclose(moved, o.vertices, atol=1e-9)
            assert o.scale == pytest.approx(shape.metres_per_unit)  # its real size
            assert family(o.family).height_m.lo - 1e-9 <= o.scale * np.ptp(shape.vertices[:, 1]) <= family(o.family).height_m.hi + 1e-9
            if o.on is None:
                assert o.vertices[:, 1].min() == pytest.approx(0.0, abs=1e-9)
            else:
                on_top += 1
                support = scene.objects[o.on]
                assert o.vertices[:, 1].min() == pytest.approx(support.vertices[:, 1].max() + TOP_LIFT, abs=1e-9)
    assert on_top >= 1  # on_top = 1.0 with tables in every scene's draw


def test_generate_cli_writes_a_scene_set_and_bad_scene_recipes_are_one_line_errors(tmp_path):
    from conftest import assert_user_error, run_cli

    good = tmp_path / "s.toml"
    good.write_text('scenes = 1\nmin_objects = 2\nmax_objects = 2\nsegments = 12\n[families]\nmug = 1\ncabinet = 1\n')
    proc = run_cli("generate", good, "--out", tmp_path / "set")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "set" / "scene_000" / "scene.json").read_text())
    assert len(doc["objects"]) == 2 and {o["family"] for o in doc["objects"]} <= {"mug", "cabinet"}
    assert all((tmp_path / "set" / "scene_000" / o["mesh"]).is_file() for o in doc["objects"])
    assert len(doc["viewpoint"]) == 3 and doc["frame"]["units"] == "metres"
    for text, needle in (("scenes = 1\n[families]\nsofa = 1\n", "unknown family 'sofa'"),
                         ("scenes = 1\nmin_objects = 5\nmax_objects = 2\n[families]\nmug = 1\n", "min_objects"),
                         ("scenes = 1\n[families]\nmug = -1\n", "[families] mug"),
                         ("scenes = 1\nfloor_half = 0\n[families]\nmug = 1\n", "floor_half")):
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        assert_user_error(run_cli("generate", bad, "--out", tmp_path / "x"), needle)
    assert_user_error(run_cli("generate", good, "--out", tmp_path / "y", "--test-fraction", "0.5"),
                      "a scene recipe takes no --test-fraction")


def test_a_mug_on_a_table_is_its_own_object_standing_on_the_top():
    """Segmentation must not merge a mug into the table it stands on: the floor is removed, the
    table top is not (it has legs under it), and the mug comes back as an object of its own whose
    base is the top's height."""
    table = _place("table", 7, [0.0, 0.0])
    top = float(table.vertices[:, 1].max())
    mug = _place("mug", 8, [0.05, -0.05], base=top + TOP_LIFT)
    scene = _scene([table, mug], [1.2, 1.6, 1.5])
    depth, cam = _capture(scene)
    seen = observe_scene(depth, cam, CaptureConfig())
    assert len(seen.objects) == 2, [len(o.points) for o in seen.objects]
    big, small = seen.objects
    assert (_owner(big.points, scene.objects) == 0).mean() > 0.98
    assert (_owner(small.points, scene.objects) == 1).all()
    band = seen.plane["band"]
    assert big.floor == pytest.approx(0.0, abs=band) and small.floor == pytest.approx(top, abs=2 * band)


def test_a_bottle_stays_one_object_though_its_neck_rises_from_its_shoulder(monkeypatch):
    """A bottle's shoulder is a dense layer well up its height with a piece (the neck) standing
    inside it: only its slope tells it from a table top (``TOP_FLATNESS``). This bottle's neck was
    split off as an object of its own on the scene bench (datasets/scenes.toml, seed 16)."""
    import sdfnet.sensing.segment as segment

    bottle = pose_shape(make_shape("bottle", 1708266129, SEGMENTS), 0.25, np.deg2rad(30), np.zeros(2), 0.0)
    depth, cam = _capture(_scene([bottle], [0.5, 0.6, 0.7]))
    assert len(observe_scene(depth, cam, CaptureConfig()).objects) == 1
    monkeypatch.setattr(segment, "TOP_FLATNESS", 0.0)  # without the flatness rule, the neck is split off
    assert len(observe_scene(depth, cam, CaptureConfig()).objects) == 2


def test_a_chair_stays_one_object_though_its_back_stands_on_its_seat():
    chair = _place("chair", 3, [0.0, 0.0], yaw=0.4)
    scene = _scene([chair], [1.3, 1.4, 1.6])
    depth, cam = _capture(scene, 480, 360)
    seen = observe_scene(depth, cam, CaptureConfig())
    assert len(seen.objects) == 1
    assert len(seen.objects[0].points) > 0.95 * (np.isfinite(depth).sum() - seen.counts["plane"])


def test_occluded_object_is_found_and_its_empty_space_stops_at_the_object_in_front():
    """A cabinet in front of a chair hides most of it: both are found, and no empty-ray sample of
    either object's evidence lies inside the other (the cabinet's pixels are not free space
    behind it)."""
    from scipy.spatial import cKDTree

    from sdfnet.fit.constraints import empty_ray_points

    chair = _place("chair", 5, [0.0, -0.9])
    cabinet = _place("cabinet", 6, [0.0, 0.2])
    scene = _scene([chair, cabinet], [0.0, 1.2, 2.4])
    depth, cam = _capture(scene)
    seen = observe_scene(depth, cam, CaptureConfig())
    owners = [np.bincount(_owner(o.points, scene.objects), minlength=2).argmax() for o in seen.objects]
    assert sorted(owners) == [0, 1], [len(o.points) for o in seen.objects]
    rng = np.random.default_rng(0)
    for obs in seen.objects:
        samples, _ = empty_ray_points(obs.empty, 4000, cKDTree(obs.points), 0.1, rng)
        for o in scene.objects:
            assert (MeshSDF(o.vertices, o.faces)(samples) > -1e-6).all()


def test_a_gap_seen_through_is_empty_space_and_a_gap_behind_an_occluder_is_hidden():
    """``gap_hidden``: the straight gap between two objects standing apart, with the floor seen
    between them, is not hidden; the same gap with a box in front of it is."""
    from sdfnet.sensing.segment import gap_hidden

    # two 60 cm cabinets, 1.2 m apart centre to centre
    left, right = _place("cabinet", 41, [-0.6, 0.0], scale=0.6), _place("cabinet", 42, [0.6, 0.0], scale=0.6)
    a = np.array([left.vertices[:, 0].max(), 0.3, 0.0])
    b = np.array([right.vertices[:, 0].min(), 0.3, 0.0])
    depth, cam = _capture(_scene([left, right], [0.0, 1.0, 2.5]))
    assert not gap_hidden(depth, cam, np.eye(3), a, b, 0.02)
    wall = trimesh.creation.box([0.5, 0.8, 0.05])
    wall.apply_translation([0.0, 0.4, 0.8])
    blocker = dataclasses.replace(left, vertices=np.asarray(wall.vertices), faces=np.asarray(wall.faces))
    depth, cam = _capture(_scene([left, right, blocker], [0.0, 1.0, 2.5]))
    assert gap_hidden(depth, cam, np.eye(3), a, b, 0.02)


def test_touching_objects_come_back_as_one_object_covering_both():
    """What the segmentation gets wrong, pinned down: two cabinets side by side with no gap are one
    connected surface, so they come back as one object holding both (the fit then finds one
    wide cabinet); it never splits one of them in two or drops one."""
    a = _place("cabinet", 11, [0.0, 0.0])
    width = float(np.ptp(a.vertices[:, 0]))
    b = _place("cabinet", 11, [width, 0.0])
    b.vertices[:, 0] -= b.vertices[:, 0].min() - a.vertices[:, 0].max()
    scene = _scene([a, b], [0.8, 1.6, 2.4])
    depth, cam = _capture(scene)
    seen = observe_scene(depth, cam, CaptureConfig())
    assert len(seen.objects) == 1
    owners = np.bincount(_owner(seen.objects[0].points, scene.objects), minlength=2)
    assert owners.min() > 200


def test_object_cut_by_the_image_border_one_object_and_an_empty_floor():
    cabinet = _place("cabinet", 12, [0.0, 0.0], scale=0.6)  # 60 cm, and a chair of 80 cm beside it
    chair = _place("chair", 13, [1.1, 0.0], scale=0.8)
    # a narrow field of view on the pair: the chair is cut by the image's edge
    depth, cam = _capture(_scene([cabinet, chair], [-0.3, 1.3, 2.2]), fov=25.0)
    cut = observe_scene(depth, cam, CaptureConfig())
    edge = np.zeros(depth.shape, bool)
    edge[:, [0, -1]] = edge[[0, -1], :] = True
    assert (cam.back_project(depth, edge & np.isfinite(depth))[:, 1] > 0.05).any()  # an object meets the border
    owners = sorted(int(np.bincount(_owner(o.points, [cabinet, chair]), minlength=2).argmax()) for o in cut.objects)
    assert owners == [0, 1]
    one = observe_scene(*_capture(_scene([chair], [1.8, 1.2, 1.9])), CaptureConfig())
    assert len(one.objects) == 1
    slab = trimesh.creation.box([1.0, 0.002, 1.0])  # flat on the floor: all of it is floor
    slab.apply_translation([0.0, 0.001, 0.0])
    depth, cam = scan_depth(slab, [1.5, 1.5, 1.5], ScanConfig(floor=True, width=160, height=120, fov=60.0))
    empty = observe_scene(depth, cam, CaptureConfig())
    assert empty.objects == [] and empty.plane is not None


def test_fifty_objects_are_segmented_and_reconstructed_within_the_bound(tiny_run):
    """50 objects on a wide floor: the segmentation finds most of them, the map reconstructs the
    largest ``max_objects`` only (with a warning naming the rest), one progress step each."""
    from sdfnet.config import ExtractConfig, InferConfig, SceneConfig
    from sdfnet.prior.model import TrainedModel
    from sdfnet.pipelines.scene import reconstruct_scene

    # smaller furniture on the scanner's 6 m floor, so that most of 50 show a few hundred pixels
    recipe = _recipe(families={"stool": 1, "cabinet": 1, "bottle": 1}, scenes=1, min_objects=50, max_objects=50,
                     floor_half=2.6, gap=0.2, segments=12, seed=2, metres={"stool": 0.45, "cabinet": 0.45, "bottle": 0.4},
                     on_top=0.0)
    scene = make_scene(recipe, 0)
    assert len(scene.objects) == 50
    scene.viewpoint = np.array([0.0, 5.0, 5.5])
    depth, cam = _capture(scene, 640, 480)
    seen = observe_scene(depth, cam, CaptureConfig())
    hits = cam.back_project(depth, np.isfinite(depth))
    shown = np.bincount(_owner(hits[hits[:, 1] > 0.03], scene.objects), minlength=50)
    assert (shown >= 200).sum() >= 30  # the view shows most of them well
    assert (shown >= 200).sum() <= len(seen.objects) <= 50
    steps = []
    model = TrainedModel.load(tiny_run, "cpu")
    infer = InferConfig(pose_iters=4, pose_batch=256, adapt_iters=0, starts=2, pose_refit_iters=0)
    results, info = reconstruct_scene(model, depth, cam, CaptureConfig(), infer, ExtractConfig(resolution=12),
                                      SceneConfig(max_objects=6), progress=lambda k, n, what: steps.append((k, n)))
    assert len(results) == 6 and steps == [(k, 6) for k in range(1, 7)]
    assert any("reconstructing the 6 largest" in w for w in info["warnings"])
    sizes = [o["points"] for o in info["objects"]]
    assert sizes == sorted(sizes, reverse=True)


def test_reconstruct_scene_cli_writes_the_map_and_evaluate_scene_scores_it(tiny_run, tmp_path):
    """``scan`` of a scene.json takes its viewpoint; ``reconstruct --scene`` writes scene.ply,
    objects/<k>.ply and objects.json (a 4x4 model -> capture transform per object, its scale, the
    nearest training shape's family), all in the capture's world; ``evaluate --scene`` scores
    it; a second run replaces it whole; ``view`` draws it; bad combinations are one-line errors."""
    from conftest import assert_user_error, png_is_not_blank, run_cli
    from sdfnet.data.scenes import write_scene

    chair = _place("chair", 21, [0.0, 0.0], scale=0.6)
    mug = _place("mug", 22, [1.2, 0.3], scale=0.6)
    scene = _scene([chair, mug], [0.6, 1.3, 2.3])
    write_scene(scene, tmp_path / "truth")
    cap = tmp_path / "cap.png"
    proc = run_cli("scan", tmp_path / "truth" / "test" / "scene.json", "--out", cap, "--floor", "--width", "160",
                   "--height", "120")  # the scene's own viewpoint
    assert proc.returncode == 0 and "0.6,1.3,2.3" in proc.stdout, proc.stdout + proc.stderr
    truth = (tmp_path / "truth" / "test" / "scene.json").read_bytes()  # its side-car would be the scene's truth
    assert_user_error(run_cli("scan", tmp_path / "truth" / "test" / "scene.json", "--out",
                              tmp_path / "truth" / "test" / "scene.png"), "not a side-car sdfnet wrote")
    assert (tmp_path / "truth" / "test" / "scene.json").read_bytes() == truth
    assert not (tmp_path / "truth" / "test" / "scene.png").exists()
    assert_user_error(run_cli("scan", tmp_path / "truth" / "test" / "objects" / "0.ply", "--out", tmp_path / "x.png"),
                      "--viewpoint")
    out = tmp_path / "map"
    fast = ["--pose-iters", "120", "--pose-batch", "1024", "--adapt-iters", "0", "--resolution", "24",
            "--pose-refit-iters", "0"]
    proc = run_cli("reconstruct", tiny_run, cap, "--scene", "--out", out, *fast)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "objects.json").read_text())
    assert len(doc["objects"]) == 2 and (out / "scene.ply").is_file()
    for o in doc["objects"]:
        assert (out / o["mesh"]).is_file() and o["family"] in ("chair", "mug") and o["points"] > 100
        t = np.asarray(o["transform"])
        assert t.shape == (4, 4) and np.allclose(t[3], [0, 0, 0, 1])
        assert np.cbrt(np.linalg.det(t[:3, :3])) == pytest.approx(o["scale"], rel=1e-6)
    dense = doc["dense_scene_queries"]
    assert dense["finest"] >= dense["coarsest"] > 0 and doc["query_ratio"] == pytest.approx(doc["queries"] / dense["finest"])
    ev = json.loads(run_cli("evaluate", "--scene", out, tmp_path / "truth" / "test" / "scene.json", "--json",
                            "--samples", "5000").stdout)
    # the tiny prior fits the big chair; its mug is a blob (its field is poor far from its six shapes)
    assert ev["objects_true"] == ev["objects_pred"] == 2 and ev["matched"] + len(ev["missed"]) == 2
    assert ev["matched"] + len(ev["invented"]) == 2 and ev["matched"] >= 1
    chair_match = [m for m in ev["matches"] if m["true"] == 0][0]
    assert chair_match["centre_error"] < 0.5 * chair_match["longest_edge"]
    assert 0.0 < ev["scene"]["fscore@0.01"] <= 1.0
    # again into the same folder: a file of the user's there is never deleted with the old map
    # (refused, kept); without it the map is replaced whole
    (out / "notes.txt").write_text("mine, beside the map")
    before = (out / "objects.json").read_bytes()
    assert_user_error(run_cli("reconstruct", tiny_run, cap, "--scene", "--out", out, *fast), "notes.txt")
    assert (out / "notes.txt").read_text() == "mine, beside the map" and (out / "objects.json").read_bytes() == before
    (out / "notes.txt").unlink()
    (out / "objects" / "9.ply").write_bytes((out / "objects" / "0.ply").read_bytes())  # a part of an older map
    assert run_cli("reconstruct", tiny_run, cap, "--scene", "--out", out, *fast).returncode == 0
    assert not (out / "objects" / "9.ply").exists() and (out / "objects.json").is_file()
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".map.")]
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert_user_error(run_cli("reconstruct", tiny_run, cap, "--scene", "--out", other, *fast), "not a scene map")
    assert (other / "notes.txt").read_text() == "mine"
    assert_user_error(run_cli("reconstruct", tiny_run, cap, "--scene", "--out", out, "--pose", "given"),
                      "--pose given does not apply with --scene")
    assert_user_error(run_cli("reconstruct", tiny_run, cap, "--scene", "--out", out, "--max-objects", "0"),
                      "--max-objects")
    cloud = tmp_path / "c.xyz"
    np.savetxt(cloud, np.random.default_rng(0).normal(size=(50, 3)))
    assert_user_error(run_cli("reconstruct", tiny_run, cloud, "--scene", "--out", out), "takes a depth capture")
    assert_user_error(run_cli("reconstruct", tiny_run, cloud, "--out", tmp_path / "m.ply", "--max-objects", "3"),
                      "--max-objects only applies with --scene")
    png = tmp_path / "view.png"
    proc = run_cli("view", out, "--screenshot", png)
    assert proc.returncode == 0, proc.stderr
    assert png_is_not_blank(png)


def test_evaluate_scene_counts_matches_misses_and_inventions(tmp_path):
    """The truth scored against itself: every object matched, F@1 % = 1 at the protocol's 100 000
    samples (at 4000, two samplings of one surface lie 1 % apart often: F@1 % 0.35-0.44; at
    30 000, 0.97-0.99); with an object left
    out it is missed; with an object far from any true one it is invented."""
    from sdfnet.config import EvalConfig
    from sdfnet.io import write_mesh
    from sdfnet.pipelines.scene import evaluate_scene
    from sdfnet.data.scenes import write_scene

    objects = [_place("cabinet", 31, [0.0, 0.0]), _place("mug", 32, [1.0, 0.0]), _place("chair", 33, [0.0, 1.2])]
    write_scene(_scene(objects, [2.0, 2.0, 2.0]), tmp_path)
    truth = tmp_path / "test" / "scene.json"
    cfg = EvalConfig()
    ev = evaluate_scene(truth, truth, cfg)
    assert ev["matched"] == 3 and ev["missed"] == [] and ev["invented"] == []
    assert all(m["fscore@0.01"] > 0.999 and m["pred"] == m["true"] for m in ev["matches"]), ev["matches"]
    assert ev["scene"]["fscore@0.01"] > 0.999
    doc = json.loads(truth.read_text())
    far = trimesh.creation.box([0.3, 0.3, 0.3])
    far.apply_translation([5.0, 0.15, 5.0])
    write_mesh(tmp_path / "test" / "objects" / "far.ply", far.vertices, far.faces)
    doc["objects"] = doc["objects"][1:] + [{**doc["objects"][0], "mesh": "objects/far.ply"}]
    pred = tmp_path / "test" / "objects.json"
    pred.write_text(json.dumps(doc))
    ev = evaluate_scene(pred, truth, cfg)
    assert ev["matched"] == 2 and ev["missed"] == [0] and ev["invented"] == [2]
    pred.write_text(json.dumps({**doc, "objects": [], "mesh": None}))  # an empty map: everything missed
    ev = evaluate_scene(pred, truth, cfg)
    assert ev["matched"] == 0 and ev["missed"] == [0, 1, 2] and ev["invented"] == [] and "scene" not in ev


def test_yaw_matrix_matches_pose():
    from sdfnet.fit.pose import yaw_matrix as pose_yaw

    assert np.allclose(yaw_matrix(0.7), pose_yaw(0.7))


def test_an_empty_floor_maps_to_no_objects_through_the_cli(tiny_run, tmp_path):
    """A capture of a bare floor: exit 0, a map with no objects and a warning saying so, no
    scene.ply."""
    from conftest import run_cli
    from sdfnet.sensing.capture import camera_json, write_depth

    slab = trimesh.creation.box([1.0, 0.002, 1.0])  # flat on the floor: all of it is floor
    slab.apply_translation([0.0, 0.001, 0.0])
    depth, cam = scan_depth(slab, [1.5, 1.5, 1.5], ScanConfig(floor=True, width=160, height=120, fov=60.0))
    cap = tmp_path / "floor.png"
    write_depth(cap, depth)
    cap.with_suffix(".json").write_text(json.dumps(camera_json(cam)))
    proc = run_cli("reconstruct", tiny_run, cap, "--scene", "--out", tmp_path / "map")
    assert proc.returncode == 0, proc.stderr
    assert "nothing stands on the floor" in proc.stderr
    doc = json.loads((tmp_path / "map" / "objects.json").read_text())
    assert doc["objects"] == [] and doc["mesh"] is None and not (tmp_path / "map" / "scene.ply").exists()


def test_objects_too_small_for_the_capture_are_said_to_be_missing():
    """Sixteen 10 cm balls beside a box, captured at 160 x 120 from 3 m: each ball is too few
    pixels to be an object, so the map finds only the box, and a warning says that small objects
    may be missing (the pixels in no object are counted) instead of passing over them in silence."""
    from sdfnet.config import ScanConfig
    from sdfnet.frame import FLOOR_Y
    from sdfnet.sensing.evidence import MIN_OBJECT_POINTS
    from sdfnet.sensing.scan import scan_depth
    from sdfnet.sensing.segment import observe_scene

    balls = [trimesh.creation.icosphere(2, radius=0.05).apply_translation([x, FLOOR_Y + 0.05, z])
             for x in (-0.8, -0.4, 0.0, 0.4) for z in (-0.6, -0.2, 0.2, 0.6)]
    box = trimesh.creation.box((0.5, 0.6, 0.5)).apply_translation([1.2, FLOOR_Y + 0.3, 0.0])
    depth, cam = scan_depth(trimesh.util.concatenate(balls + [box]), [0.3, 1.8, 3.0],
                            ScanConfig(floor=True, width=160, height=120, fov=60.0))
    obs = observe_scene(depth, cam)
    assert len(obs.objects) == 1 and obs.counts["strays"] >= MIN_OBJECT_POINTS, obs.counts
    assert any("may be missing" in w and f"{obs.counts['strays']} pixels" in w for w in obs.warnings), obs.warnings


def test_a_mug_beside_a_chair_comes_back_at_both_real_sizes():
    """Issue 29's scene hard case: a 6 cm mug on the floor beside a 90 cm chair, in one capture,
    through the shipped prior. Both are found, each is taken for its family, and each mesh is
    about as tall as its object: every start is scaled so its code is as tall as the object's
    points and the fit keeps each scale within ``POSE_SCALE_SLACK`` of its start. (One size for the
    scene would put them 14x apart; the tiny test prior took the mug for a chair 2.4x too tall.)"""
    from sdfnet.config import ExtractConfig, InferConfig
    from sdfnet.fit.pose import POSE_SCALE_SLACK
    from sdfnet.pipelines.scene import reconstruct_scene
    from sdfnet.prior.model import TrainedModel

    chair = _place("chair", 3, [0.0, 0.0], yaw=0.4, scale=0.9)
    mug = _place("mug", 8, [0.6, 0.3], yaw=1.0, scale=0.1)
    scene = _scene([chair, mug], [1.3, 1.4, 1.6])
    depth, cam = _capture(scene, 480, 360)
    infer = InferConfig(pose_iters=60, pose_batch=512, adapt_iters=0, starts=2, pose_refit_iters=30)
    results, info = reconstruct_scene(TrainedModel.shipped(device="cpu"), depth, cam, CaptureConfig(), infer,
                                      ExtractConfig(resolution=40))
    assert [o["family"] for o in info["objects"]] == ["chair", "mug"] and not info["failed"], info["warnings"]
    for res, truth in zip(results, (chair, mug)):
        ratio = np.ptp(res.vertices[:, 1]) / np.ptp(truth.vertices[:, 1])
        assert 1 / POSE_SCALE_SLACK < ratio < POSE_SCALE_SLACK, ratio
