"""Depth captures in their own frame (``--pose auto``, ``segment.observe_posed``): up and the
floor from the support plane, in an extrinsic's room frame or the camera's own; the object as the
largest cluster above the floor; empty rays that stay outside the object; hard cases in one line."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import trimesh

from sdfnet.sensing.capture import camera_json, write_depth
from sdfnet.config import CaptureConfig, ScanConfig
from sdfnet.geometry.distance import MeshSDF
from sdfnet.errors import SdfnetError
from sdfnet.sensing.segment import observe_posed
from sdfnet.sensing.scan import scan_depth

ROOM_SCALE, ROOM_SHIFT = 1.8, np.array([2.5, 0.7, -1.5])
"""The object's room: 1.8x the model's units, its floor at y = 0.7 - 0.75 * 1.8 off the origin."""


def _sphere(radius: float, x: float, floor: float) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(4, radius=radius)
    m.apply_translation([x, floor + radius, 0.0])
    return m


def _room_capture(meshes, floor: bool = True, eye=(1.5, 1.2, 2.2)):
    """A capture of ``meshes`` standing on y = 0 scaled and shifted into the room frame, seen
    from ``eye`` (model units, moved the same way)."""
    mesh = trimesh.util.concatenate(meshes)
    mesh.apply_scale(ROOM_SCALE)
    mesh.apply_translation(ROOM_SHIFT)
    eye = np.asarray(eye) * ROOM_SCALE + ROOM_SHIFT
    depth, cam = scan_depth(mesh, eye, ScanConfig(floor=floor, width=96, height=72))
    return mesh, depth, cam


@pytest.mark.parametrize("extrinsic", [True, False], ids=["room-frame", "camera-frame"])
def test_observe_posed_finds_up_floor_and_the_object_in_its_own_frame(extrinsic):
    """With the extrinsic, up is the room's +y and the floor its height; without one, both come
    out in the camera's frame (up = R @ +y). Either way the object points lie on the sphere,
    none on the floor, and every empty-ray sample lies outside the sphere."""
    from scipy.spatial import cKDTree

    from sdfnet.fit.constraints import empty_ray_points

    mesh, depth, cam = _room_capture([_sphere(0.5, 0.0, 0.0)])
    floor_room = ROOM_SHIFT[1]
    seen = cam if extrinsic else dataclasses.replace(cam, extrinsic=None)
    obs = observe_posed(depth, seen, CaptureConfig(plane_threshold=0.01 * ROOM_SCALE))
    R, t = cam.extrinsic[:3, :3], cam.extrinsic[:3, 3]
    up = np.array([0.0, 1.0, 0.0]) if extrinsic else R @ [0.0, 1.0, 0.0]
    floor = floor_room if extrinsic else float(up @ (R @ [0.0, floor_room, 0.0] + t))
    assert np.degrees(np.arccos(np.clip(obs.up @ up, -1, 1))) < 0.5
    assert abs(obs.floor - floor) < 1e-3 * ROOM_SCALE
    room = obs.points if extrinsic else (obs.points - t) @ R
    sdf = MeshSDF(mesh.vertices, mesh.faces)
    assert np.abs(sdf(room)).max() < 1e-6 and len(room) > 500
    assert any("no extrinsic" in w for w in obs.warnings) != extrinsic
    pts, _ = empty_ray_points(obs.empty, 2000, cKDTree(obs.points), 0.1, np.random.default_rng(0))
    pts_room = pts if extrinsic else (pts - t) @ R
    assert (sdf(pts_room) >= -1e-9).all()
    assert (pts_room[:, 1] >= floor_room - 1e-9).all()  # the box around the object starts at the floor


def test_two_objects_in_view_warn_and_keep_the_largest():
    mesh, depth, cam = _room_capture([_sphere(0.45, -0.7, 0.0), _sphere(0.3, 0.8, 0.0)], eye=(0.3, 1.2, 2.6))
    obs = observe_posed(depth, cam, CaptureConfig(plane_threshold=0.01 * ROOM_SCALE))
    big = _sphere(0.45, -0.7, 0.0)
    big.apply_scale(ROOM_SCALE)
    big.apply_translation(ROOM_SHIFT)
    assert np.abs(MeshSDF(big.vertices, big.faces)(obs.points)).max() < 1e-6
    assert any(w.startswith("2 objects in view") and "only the largest" in w for w in obs.warnings), obs.warnings
    assert obs.counts["other_objects"] > 50


def test_no_floor_and_no_extrinsic_asks_for_up_and_up_alone_works():
    _, depth, cam = _room_capture([_sphere(0.5, 0.0, 0.0)], floor=False)
    bare = dataclasses.replace(cam, extrinsic=None)
    with pytest.raises(SdfnetError, match=r"no floor found.*pass --up X,Y,Z"):
        observe_posed(depth, bare)
    obs = observe_posed(depth, bare, up=cam.extrinsic[:3, :3] @ [0.0, 1.0, 0.0])
    assert obs.floor is None and obs.plane is None and len(obs.points) > 500


def test_depths_in_millimetres_are_refused_naming_depth_scale():
    _, depth, cam = _room_capture([_sphere(0.5, 0.0, 0.0)])
    with pytest.raises(SdfnetError, match="millimetres.*--depth-scale"):
        observe_posed(depth * 1000, dataclasses.replace(cam, extrinsic=None))


def test_intrinsic_only_capture_reconstructs_in_the_camera_frame(tiny_run, tiny_dataset, tmp_path):
    """``sdfnet reconstruct RUN CAP.png`` with a bare intrinsic camera file: pose auto implied
    (said in a warning), up and floor from the plane, the mesh written in the camera's frame
    around the object's pixels, the transform in ``--json``."""
    from conftest import run_cli
    from sdfnet.data.dataset import read_manifest
    from sdfnet.io import load_mesh

    shape = [s for s in read_manifest(tiny_dataset)["shapes"] if s["split"] == "train"][0]
    gt = load_mesh(tiny_dataset / shape["mesh"])
    gt.apply_scale(2.0)
    depth, cam = scan_depth(gt, np.array([3.0, 2.4, 3.6]), ScanConfig(floor=True, width=96, height=72))
    path = tmp_path / "cap.png"
    write_depth(path, depth)
    (tmp_path / "cap.json").write_text(json.dumps(camera_json(dataclasses.replace(cam, extrinsic=None))))
    out = tmp_path / "rec.ply"
    p = run_cli("reconstruct", tiny_run, path, "--out", out, "--iters", "40", "--pose-iters", "80",
                "--resolution", "24", "--adapt-iters", "0", "--json")
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout)
    assert any("no extrinsic" in w for w in rep["warnings"]) and rep["plane"]["removed"]
    m = np.array(rep["pose"]["transform"])
    assert 1.0 < rep["pose"]["scale"] < 4.0  # a tiny model: the size within 2x of the truth's 2
    # the model's floor lands on the camera-frame floor: the transform carries it along up
    up = np.array(rep["pose"]["up"])
    assert abs(up @ (m @ [0.0, -0.75, 0.0, 1.0])[:3] - rep["pose"]["floor"]) < 1e-6
    R, t = cam.extrinsic[:3, :3], cam.extrinsic[:3, 3]
    truth_cam = gt.vertices @ R.T + t
    lo, hi = truth_cam.min(0), truth_cam.max(0)
    centre = load_mesh(out).vertices.mean(0)
    assert ((centre > lo - 0.5 * (hi - lo)) & (centre < hi + 0.5 * (hi - lo))).all(), (centre, lo, hi)


def test_noise_of_one_percent_of_size_still_finds_up_and_the_floor():
    """Depth noise sigma = 1 % of the object's size (its diameter, 1 unit in the model frame):
    up within 1 degree, the floor within 2 sigma, and almost no floor left among the object's
    points."""
    _, clean, cam = _room_capture([_sphere(0.5, 0.0, 0.0)])
    sigma = 0.01 * ROOM_SCALE
    noisy = clean + np.random.default_rng(0).normal(scale=sigma, size=clean.shape)
    obs = observe_posed(noisy, dataclasses.replace(cam, extrinsic=None))
    up = cam.extrinsic[:3, :3] @ [0.0, 1.0, 0.0]
    assert np.degrees(np.arccos(np.clip(obs.up @ up, -1, 1))) < 1.0
    floor = float(up @ (cam.extrinsic[:3, :3] @ [0.0, ROOM_SHIFT[1], 0.0] + cam.extrinsic[:3, 3]))
    assert abs(obs.floor - floor) < 2 * sigma
    assert ((obs.points @ obs.up - floor) > sigma).mean() > 0.97


def test_two_objects_in_a_cloud_keep_the_largest_with_a_warning_and_fragments_stay():
    """A posed cloud of two objects keeps the bigger one; a leg-like fragment beside the big one
    (a sparse cloud's gap) stays with it, a stray far away does not."""
    from sdfnet.sensing.evidence import object_clusters, object_mask, other_objects_warning

    rng = np.random.default_rng(0)
    big = rng.normal(size=(3000, 3))
    big = 0.5 * big / np.linalg.norm(big, axis=1, keepdims=True)
    small = 0.3 * big[:1200] + [2.0, 0.0, 0.0]
    fragment = rng.uniform(-0.01, 0.01, (10, 3)) + [0.575, -0.1, 0.0]  # 0.08 off: beyond 4 spacings, inside the box
    stray = rng.uniform(-0.02, 0.02, (5, 3)) + [0.0, 0.0, 5.0]
    pts = np.concatenate([big, small, fragment, stray])
    labels = object_clusters(pts)
    assert len(set(labels[4200:4210]) & set(labels[:3000])) == 0  # the fragment is a cluster of its own
    mask, others = object_mask(pts)
    assert mask[:3000].all() and not mask[3000:4200].any()
    assert mask[4200:4210].all() and not mask[4210:].any()
    assert others == [1200] and other_objects_warning(int(mask.sum()), others)[0].startswith("2 objects in view")


def test_room_capture_with_pose_auto_through_the_cli(tiny_run, tiny_dataset, tmp_path):
    """A capture of a shape at its real size (metres), far from the origin: `--pose auto` finds the
    room's floor, and the mesh comes back in the room frame around the object, with no size
    warning; a zero --up is a one-line error."""
    from conftest import assert_user_error, run_cli
    from sdfnet.data.dataset import read_manifest
    from sdfnet.io import load_mesh

    shape = [s for s in read_manifest(tiny_dataset)["shapes"] if s["split"] == "train"][0]
    gt = load_mesh(tiny_dataset / shape["metric_mesh"])
    gt.apply_translation(ROOM_SHIFT)
    eye = np.array([1.6, 1.3, 2.1]) * shape["height_m"] + ROOM_SHIFT
    depth, cam = scan_depth(gt, eye, ScanConfig(floor=True, width=96, height=72))
    path = tmp_path / "room.png"
    write_depth(path, depth)
    (tmp_path / "room.json").write_text(json.dumps(camera_json(cam)))
    out = tmp_path / "rec.ply"
    # --family: the tiny run's codes alone may take a chair for a mug, whose prior would warn of its size
    flags = ["--iters", "40", "--pose-iters", "80", "--resolution", "24", "--adapt-iters", "0", "--family", shape["family"]]
    assert_user_error(run_cli("reconstruct", tiny_run, path, "--out", out, "--pose", "auto", "--up", "0,0,0", *flags),
                      "not all zero")
    p = run_cli("reconstruct", tiny_run, path, "--out", out, "--json", *flags)
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout)
    floor = ROOM_SHIFT[1] + gt.bounds[0, 1] - ROOM_SHIFT[1]
    assert rep["plane"]["removed"] and abs(rep["pose"]["floor"] - floor) < 0.01 and rep["warnings"] == []
    lo, hi = gt.bounds
    centre = load_mesh(out).vertices.mean(0)
    assert ((centre > lo - 0.5 * (hi - lo)) & (centre < hi + 0.5 * (hi - lo))).all(), (centre, lo, hi)


def test_an_up_a_quarter_turn_off_is_warned_about_when_the_floor_is_in_view():
    """``--up`` 90 degrees off on a capture whose floor is in view: no plane lies near it, but the
    floor the capture finds without ``--up`` does, and a warning says so (it names the plane's
    normal); the right ``--up`` gives no such warning."""
    _, depth, cam = _room_capture([_sphere(0.5, 0.0, 0.0)])
    wrong = observe_posed(depth, cam, up=[1.0, 0.0, 0.0])
    assert any("is --up the floor's normal" in w and "90 degrees" in w for w in wrong.warnings), wrong.warnings
    right = observe_posed(depth, cam, up=[0.0, 1.0, 0.0])
    assert not any("is --up the floor's normal" in w for w in right.warnings), right.warnings
