"""Depth captures: Open3D's file formats and back-projection, what the pixels say (flying pixels,
support plane, empty rays), and every hard case refused in one line."""

from __future__ import annotations

import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from sdfnet.sensing.capture import Camera, camera_json, read_camera, read_depth, write_depth
from sdfnet.config import CaptureConfig, ScanConfig
from sdfnet.geometry.distance import MeshSDF
from sdfnet.errors import SdfnetError
from sdfnet.sensing.evidence import cube_segments, flying_pixels, observe, support_plane
from sdfnet.sensing.scan import scan_depth, scan_file
from sdfnet.frame import FLOOR_Y

# What open3d.io.write_pinhole_camera_parameters writes (Open3D 0.20, open3d/io/PinholeCameraParameters JSON):
# matrices column-major, extrinsic world->camera. This one: fx 500, fy 480, cx 319.5, cy 239.5,
# a camera 2 units behind the origin along -z (world->camera translation +2 in z), 90-degree yaw.
OPEN3D_PARAMETERS = """{
	"class_name" : "PinholeCameraParameters",
	"extrinsic" :
	[
		0.0, 0.0, -1.0, 0.0,
		0.0, 1.0, 0.0, 0.0,
		1.0, 0.0, 0.0, 0.0,
		0.25, -0.5, 2.0, 1.0
	],
	"intrinsic" :
	{
		"height" : 480,
		"intrinsic_matrix" :
		[
			500.0, 0.0, 0.0,
			0.0, 480.0, 0.0,
			319.5, 239.5, 1.0
		],
		"width" : 640
	},
	"version_major" : 1,
	"version_minor" : 0
}"""


def _sphere_mesh(radius=0.5, centre=(0.0, -0.25, 0.0)):
    m = trimesh.creation.icosphere(4, radius=radius)
    m.apply_translation(centre)
    return m


def test_open3d_camera_file_loads_unchanged_and_round_trips(tmp_path):
    f = tmp_path / "cam.json"
    f.write_text(OPEN3D_PARAMETERS)
    cam = read_camera(f)
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (640, 480, 500.0, 480.0, 319.5, 239.5)
    # column-major: the last four numbers are the translation column and (0, 0, 0, 1)
    assert cam.extrinsic[:3, 3].tolist() == [0.25, -0.5, 2.0] and cam.extrinsic[3].tolist() == [0, 0, 0, 1]
    assert cam.extrinsic[0].tolist() == [0.0, 0.0, 1.0, 0.25]
    g = tmp_path / "again.json"
    g.write_text(json.dumps(camera_json(cam)))
    again = read_camera(g)
    assert np.array_equal(again.extrinsic, cam.extrinsic)
    assert camera_json(again) == json.loads(OPEN3D_PARAMETERS)
    # write_pinhole_camera_intrinsic's bare object: no extrinsic, pose unknown
    h = tmp_path / "intrinsic.json"
    h.write_text(json.dumps(json.loads(OPEN3D_PARAMETERS)["intrinsic"]))
    assert read_camera(h).extrinsic is None and read_camera(h).fx == 500.0


def test_back_projection_is_open3d_formula_on_a_synthetic_image(tmp_path):
    """Pixel (u, v) at depth z -> ((u - cx) z / fx, (v - cy) z / fy, z), then the inverse of the
    world->camera extrinsic, as create_from_depth_image computes it."""
    f = tmp_path / "cam.json"
    f.write_text(OPEN3D_PARAMETERS)
    cam = Camera(8, 6, 500.0, 480.0, 3.5, 2.25, read_camera(f).extrinsic)
    rng = np.random.default_rng(0)
    z = rng.uniform(0.5, 4.0, size=(6, 8))
    ours = cam.to_world((cam.pixel_rays() * z[..., None]).reshape(-1, 3))
    v, u = np.mgrid[0:6, 0:8]
    cam_pts = np.stack([(u - 3.5) * z / 500.0, (v - 2.25) * z / 480.0, z, np.ones_like(z)], -1).reshape(-1, 4)
    expected = (np.linalg.inv(cam.extrinsic) @ cam_pts.T).T[:, :3]
    np.testing.assert_allclose(ours, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cam.centre(), np.linalg.inv(cam.extrinsic)[:3, 3], atol=1e-12)


def test_depth_png_and_npy_round_trip_with_no_return(tmp_path):
    depth = np.array([[1.0, 2.5, np.nan], [0.0004, 65.535, 3.0]])
    write_depth(tmp_path / "d.png", depth, 1000.0)
    from PIL import Image

    with Image.open(tmp_path / "d.png") as im:
        assert im.mode.startswith("I;16")
        raw = np.asarray(im)
    assert raw.tolist() == [[1000, 2500, 0], [1, 65535, 3000]]  # a tiny return stays a return
    back = read_depth(tmp_path / "d.png", 1000.0)
    assert np.isnan(back[0, 2]) and np.nanmax(np.abs(back - depth)[~np.isnan(depth)][[0, 1, 3, 4]]) <= 0.5e-3
    write_depth(tmp_path / "d.npy", depth)
    assert np.isnan(read_depth(tmp_path / "d.npy")[0, 2]) and read_depth(tmp_path / "d.npy")[1, 1] == np.float32(65.535)
    with pytest.raises(SdfnetError, match="does not fit a 16-bit PNG"):
        write_depth(tmp_path / "big.png", np.array([[70.0]]), 1000.0)
    assert not (tmp_path / "big.png").exists()


def test_scan_depth_hits_lie_on_the_mesh_and_the_floor():
    mesh = _sphere_mesh()
    depth, cam = scan_depth(mesh, (1.5, 1.0, 2.0), ScanConfig(floor=True, width=64, height=48))
    hit = np.isfinite(depth)
    pts = cam.back_project(depth, hit)
    on_mesh = np.abs(MeshSDF(mesh.vertices, mesh.faces)(pts)) < 1e-9
    on_floor = np.abs(pts[:, 1] - mesh.bounds[0, 1]) < 1e-9
    assert (on_mesh | on_floor).all() and on_mesh.sum() > 200 and on_floor.sum() > 200
    np.testing.assert_allclose(cam.centre(), [1.5, 1.0, 2.0], atol=1e-12)


def test_flying_pixels_between_surfaces_are_dropped_edges_and_slopes_kept():
    depth = np.full((10, 12), 4.0)
    depth[:, :5] = 2.0                # foreground on the left, background at 4
    depth[:, 5] = 3.0                 # mixed pixels at the silhouette
    depth[:, 9:] = np.nan             # no return on the right: the background's edge at column 8
    fly = flying_pixels(depth, 0.03)
    assert fly[:, 5].all() and fly.sum() == 10
    ramp = np.tile(np.linspace(2.0, 2.6, 12), (10, 1))  # a slope: 2.3 % of depth per pixel at most
    assert not flying_pixels(ramp, 0.03).any()


def test_support_plane_is_the_floor_under_a_table_top_not_the_top():
    rng = np.random.default_rng(1)
    floor = np.c_[rng.uniform(-2, 2, 3000), np.full(3000, FLOOR_Y), rng.uniform(-2, 2, 3000)]
    top = np.c_[rng.uniform(-0.5, 0.5, 2000), np.full(2000, 0.0), rng.uniform(-0.5, 0.5, 2000)]
    legs = np.c_[rng.choice([-0.45, 0.45], 400), rng.uniform(FLOOR_Y, 0, 400), rng.choice([-0.45, 0.45], 400)]
    pts = np.concatenate([floor, top, legs]) + rng.normal(scale=0.002, size=(5400, 3))
    plane, inl = support_plane(pts, np.array([0.0, 1.0, 0.0]), 0.01)
    assert abs(plane["height"] - FLOOR_Y) < 0.002 and plane["tilt_deg"] < 1.0
    assert inl[:3000].mean() > 0.99 and not inl[3000:5000].any()
    plane, inl = support_plane(np.concatenate([top, legs[legs[:, 1] > -0.2]]), np.array([0.0, 1.0, 0.0]), 0.01)
    assert plane is None or plane["height"] < -0.19  # the top has legs below it: never the support


def test_empty_ray_samples_are_outside_the_shape_and_bounded_exactly():
    """Every empty-ray row is truly outside the mesh (sdf >= 0) and its upper bound (distance to
    the nearest observed point) is at least the true sdf; none leaves the image's frustum."""
    from scipy.spatial import cKDTree

    from sdfnet.fit.constraints import empty_ray_points

    mesh = _sphere_mesh()
    depth, cam = scan_depth(mesh, (1.5, 1.0, 2.0), ScanConfig(floor=True, width=64, height=48))
    obs = observe(depth, cam, CaptureConfig())
    assert obs.plane["removed"] and obs.counts["object"] > 300
    pts, upper = empty_ray_points(obs.empty, 2000, cKDTree(obs.points), 0.1, np.random.default_rng(0))
    sdf = MeshSDF(mesh.vertices, mesh.faces)(pts)
    assert len(pts) == 2000 and (sdf >= -1e-9).all() and (upper >= sdf - 1e-9).all()
    assert (np.abs(pts) <= 1 + 1e-9).all() and (pts[:, 1] > FLOOR_Y).all()
    cam_pts = (cam.extrinsic[:3, :3] @ pts.T).T + cam.extrinsic[:3, 3]
    u, v = cam.fx * cam_pts[:, 0] / cam_pts[:, 2] + cam.cx, cam.fy * cam_pts[:, 1] / cam_pts[:, 2] + cam.cy
    assert (u > -0.5).all() and (u < cam.width - 0.5).all() and (v > -0.5).all() and (v < cam.height - 0.5).all()
    near = (upper < 0.4).mean()
    assert near >= 0.7  # three quarters were asked near the silhouette (some candidates fall short)


def test_misses_ignore_uses_only_background_rays():
    mesh = _sphere_mesh()
    depth, cam = scan_depth(mesh, (1.5, 1.0, 2.0), ScanConfig(width=48, height=36))  # no floor: misses only
    assert observe(depth, cam, CaptureConfig(misses="free")).empty is not None
    assert observe(depth, cam, CaptureConfig(misses="ignore")).empty is None


def test_cube_segments_slab_method():
    near, far = cube_segments(np.array([0.0, 0.0, -3.0]), np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0],
                                                                     [0.6, 0.0, 0.8]]))
    assert near[0] == 2.0 and far[0] == 4.0 and near[1] > far[1]
    np.testing.assert_allclose([near[2], far[2]], [2.5, 1 / 0.6], atol=1e-12)  # enters z = -1, leaves x = 1


def test_floor_in_the_wrong_place_is_reported_and_kept():
    mesh = _sphere_mesh()
    mesh.apply_translation([0, 0.9, 0])  # stands on y = 0.15: as if the extrinsic were 0.9 off
    depth, cam = scan_depth(mesh, (1.5, 1.5, 2.0), ScanConfig(floor=True, width=64, height=48))
    obs = observe(depth, cam, CaptureConfig())
    assert obs.plane is not None and not obs.plane["removed"]
    assert any("support plane lies at y = 0.150" in w for w in obs.warnings)


# ----------------------------------------------------------------------------- through the CLI

@pytest.fixture(scope="module")
def cap(tiny_run, tmp_path_factory) -> SimpleNamespace:
    root = tmp_path_factory.mktemp("captures")
    mesh = root / "mesh.ply"
    _sphere_mesh().export(mesh)
    run = root / "run"
    shutil.copytree(tiny_run, run)
    good = root / "good.png"
    scan_file(mesh, (1.5, 1.0, 2.0), good, ScanConfig(floor=True, width=64, height=48))
    scan_file(mesh, (1.5, 1.0, 2.0), root / "bare.png", ScanConfig(width=64, height=48))  # no floor in view
    cam = json.loads((root / "good.json").read_text())
    depth = read_depth(good)

    def capture(name: str, d=None, camera=None):
        p = root / f"{name}.png"
        write_depth(p, depth if d is None else d)
        (root / f"{name}.json").write_text(json.dumps(cam if camera is None else camera))
        return p

    from PIL import Image

    Image.fromarray(np.full((48, 64), 7, np.uint8)).save(root / "eight.png")
    (root / "eight.json").write_text(json.dumps(cam))
    Image.fromarray(np.full((48, 64, 3), 7, np.uint8)).save(root / "rgb.png")
    (root / "rgb.json").write_text(json.dumps(cam))
    shutil.copy(good, root / "nocam.png")
    inf = np.where(np.isnan(depth), 0, depth).astype(np.float32)
    inf[3, 3] = np.inf
    np.save(root / "inf.npy", inf)
    (root / "inf.json").write_text(json.dumps(cam))
    sheared = json.loads(json.dumps(cam))
    sheared["extrinsic"][0] *= 2.0
    on_floor = cam_world_height(depth, read_camera(root / "good.json")) < FLOOR_Y + 0.005
    floor_only = np.where(on_floor, depth, np.nan)
    few = floor_only.copy()
    obj = np.flatnonzero(~on_floor & np.isfinite(depth))[:8]
    few.ravel()[obj] = depth.ravel()[obj]
    return SimpleNamespace(
        root=root, run=run, mesh=mesh, good=good, new=root / "out.ply",
        zero=capture("zero", np.zeros_like(depth)),
        malformed=capture("malformed", camera={"intrinsic": {"width": 64}}),
        small=capture("small", camera={**cam, "intrinsic": {**cam["intrinsic"], "width": 32}}),
        sheared=capture("sheared", camera=sheared),
        intrinsic_only=capture("intrinsic_only", read_depth(root / "bare.png"), cam["intrinsic"]),
        scale=good, floor_only=capture("floor_only", floor_only), few=capture("few", few))


def cam_world_height(depth: np.ndarray, cam: Camera) -> np.ndarray:
    """World y ``(h, w)`` of every pixel (a no-return pixel gets the camera's)."""
    pts = cam.to_world((cam.pixel_rays() * np.nan_to_num(depth)[..., None]).reshape(-1, 3))
    return pts[:, 1].reshape(depth.shape)


CAPTURE_CASES = [
    ("all-zero", lambda c: [c.zero], "no pixel has a depth"),
    ("eight-bit", lambda c: [c.root / "eight.png"], "8-bit"),
    ("rgb", lambda c: [c.root / "rgb.png"], "colour"),
    ("camera-missing", lambda c: [c.root / "nocam.png"], "no camera file"),
    ("camera-malformed", lambda c: [c.malformed], "not an Open3D camera file"),
    ("camera-size", lambda c: [c.small], "describes 32x48"),
    ("non-rigid", lambda c: [c.sheared], "not a rigid transform"),
    ("no-extrinsic-no-floor", lambda c: [c.intrinsic_only], "pass --up X,Y,Z"),
    ("floor-flag-on-a-capture", lambda c: [c.good, "--pose", "auto", "--floor", "0"], "drop --floor"),
    ("depth-scale-1000x", lambda c: [c.scale, "--depth-scale", "1"], "--depth-scale"),
    ("depth-scale-1000x-small", lambda c: [c.scale, "--depth-scale", "1000000"], "--depth-scale"),
    ("inf-depth", lambda c: [c.root / "inf.npy"], "Inf"),
    ("floor-alone", lambda c: [c.floor_only, "--pose", "given"], "only the support plane"),
    ("few-pixels", lambda c: [c.few, "--pose", "given"], "pixels see an object inside"),
    ("floor-alone-posed", lambda c: [c.floor_only], "no object in view"),
    ("few-pixels-posed", lambda c: [c.few], "no object in view"),
    ("viewpoint-given", lambda c: [c.good, "--viewpoint", "1,1,1"], "drop --viewpoint"),
    ("bad-misses", lambda c: [c.good, "--misses", "sometimes"], "--misses"),
]


@pytest.mark.parametrize("argv, needle", [c[1:] for c in CAPTURE_CASES], ids=[c[0] for c in CAPTURE_CASES])
def test_bad_capture_is_refused_in_one_line_leaving_nothing(cap, argv, needle, capsys):
    from sdfnet.cli import main

    before = sorted(p.name for p in cap.root.iterdir())
    try:
        rc = main([str(a) for a in ["reconstruct", cap.run, *argv(cap), "--out", cap.new, "--iters", "2",
                                    "--resolution", "8"]])
    except SystemExit as e:
        rc = e.code
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("sdfnet: error:"), err
    assert needle in lines[0], (needle, lines[0])
    assert sorted(p.name for p in cap.root.iterdir()) == before


def test_scan_to_png_then_reconstruct_the_capture(cap, tmp_path, capsys):
    """The depth path end to end through the CLI: the camera file beside the image, the floor found
    and removed, empty rays used, the mesh in the capture's world frame."""
    from sdfnet.cli import main

    out = tmp_path / "rec.ply"
    assert main(["reconstruct", str(cap.run), str(cap.good), "--out", str(out), "--pose", "given", "--iters", "5",
                 "--resolution", "16", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["input"] == "capture" and rep["plane"]["removed"] and abs(rep["plane"]["height"] - FLOOR_Y) < 1e-3
    assert rep["pixels"]["object"] > 300 and rep["empty_rays"] > 100 and rep["warnings"] == []
    np.testing.assert_allclose(rep["viewpoint"], [1.5, 1.0, 2.0], atol=1e-9)
    assert out.is_file() and len(trimesh.load(out).faces) > 0
    npy = tmp_path / "good.npy"
    write_depth(npy, read_depth(cap.good))
    shutil.copy(cap.good.with_suffix(".json"), npy.with_suffix(".json"))
    assert main(["reconstruct", str(cap.run), str(npy), "--out", str(tmp_path / "r2.ply"), "--pose", "given", "--iters", "5",
                 "--resolution", "16", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["pixels"] == rep["pixels"]


def test_noisy_capture_keeps_the_floor_out_of_the_object():
    """Depth noise sigma = 1 % of the object's size: the floor is still found and removed."""
    mesh = _sphere_mesh()
    depth, cam = scan_depth(mesh, (1.5, 1.0, 2.0), ScanConfig(floor=True, width=64, height=48, noise=0.01))
    obs = observe(depth, cam, CaptureConfig())  # the default threshold: the band widens to the noise
    assert obs.plane["removed"] and abs(obs.plane["height"] - FLOOR_Y) < 0.01
    assert (obs.points[:, 1] > FLOOR_Y + 0.01).mean() > 0.97


def test_object_cut_by_the_image_border_is_not_carved():
    """A narrow field of view cuts the sphere at the image border: pixels outside the image are
    no evidence, so no empty-ray row lands in the unseen part (all lie outside the true shape)."""
    from scipy.spatial import cKDTree

    from sdfnet.fit.constraints import empty_ray_points

    mesh = _sphere_mesh()
    depth, cam = scan_depth(mesh, (1.5, 1.0, 2.0), ScanConfig(floor=True, width=64, height=48, fov=20.0))
    border = np.zeros(depth.shape, bool)
    border[[0, -1]], border[:, [0, -1]] = True, True
    pts = cam.back_project(depth, border & np.isfinite(depth))
    assert (np.abs(MeshSDF(mesh.vertices, mesh.faces)(pts)) < 1e-9).sum() > 20  # the sphere meets the border
    obs = observe(depth, cam, CaptureConfig())
    pts, upper = empty_ray_points(obs.empty, 1000, cKDTree(obs.points), 0.1, np.random.default_rng(0))
    assert (MeshSDF(mesh.vertices, mesh.faces)(pts) >= -1e-9).all()


def test_nan_in_a_float_depth_is_no_return(tmp_path):
    d = np.full((4, 5), 2.0, np.float32)
    d[1, 2], d[2, 3] = np.nan, 0.0
    np.save(tmp_path / "d.npy", d)
    back = read_depth(tmp_path / "d.npy")
    assert np.isnan(back).sum() == 2 and np.nanmin(back) == 2.0


def test_a_capture_is_read_at_the_depth_scale_its_sdfnet_camera_file_records(tmp_path):
    """``sdfnet scan --depth-scale 5000`` records the scale in its camera file; ``reconstruct``
    reads it when no --depth-scale is given (the flag still wins), so the same scene at two scales
    gives the same depths, to half a PNG step."""
    from sdfnet.pipelines.capture import load_input
    from sdfnet.sensing.scan import scan_file

    mesh = tmp_path / "ball.ply"
    trimesh.creation.icosphere(2, radius=0.5).export(mesh)
    scan_file(mesh, (1.5, 1.0, 2.0), tmp_path / "a.png", ScanConfig(width=32, height=24))
    scan_file(mesh, (1.5, 1.0, 2.0), tmp_path / "b.png", ScanConfig(width=32, height=24, depth_scale=5000))
    _, da, _ = load_input(tmp_path / "a.png", None, CaptureConfig(), False, [])
    _, db, _ = load_input(tmp_path / "b.png", None, CaptureConfig(), False, [])
    assert np.isfinite(da).sum() > 100 and np.array_equal(np.isfinite(da), np.isfinite(db))
    assert np.allclose(np.nan_to_num(da), np.nan_to_num(db), rtol=0, atol=0.5 / 1000 + 0.5 / 5000)
    _, dc, _ = load_input(tmp_path / "b.png", None, CaptureConfig(depth_scale=1000), False, [])
    assert np.allclose(np.nan_to_num(dc), 5 * np.nan_to_num(db), rtol=1e-9, atol=0)
