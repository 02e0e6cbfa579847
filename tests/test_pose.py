"""Pose groundwork (sdfnet/fit/pose.py): the up turn, the similarity transform, and a joint fit of
pose and code that recovers a known yaw, shift and scale of the decoder's own field."""

import numpy as np
import pytest
import torch

from sdfnet.config import InferConfig
from sdfnet.errors import SdfnetError
from sdfnet.fit.constraints import Constraints
from sdfnet.sensing.capture import up_rotation
from sdfnet.fit.pose import (
    YAW_HYPOTHESES,
    Pose,
    fit_pose,
    pose_starts,
    representative_codes,
    start_scores,
    yaw_hypotheses,
    yaw_matrix,
)
from sdfnet.frame import FLOOR_Y


@pytest.mark.parametrize("up", [(0, 1, 0), (0, 0, 1), (1, 2, 3), (0, -1, 0), (1e-9, -1, 0), (-0.2, -0.9, 0.1)])
def test_up_rotation_is_a_proper_rotation_taking_up_to_plus_y(up):
    r = up_rotation(np.array(up, float))
    u = np.array(up, float) / np.linalg.norm(up)
    assert np.allclose(r @ u, [0, 1, 0], atol=1e-9)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(r), 1.0)


def test_up_rotation_refuses_a_zero_vector():
    with pytest.raises(SdfnetError, match="finite non-zero"):
        up_rotation(np.zeros(3))


def test_pose_matrix_puts_the_model_floor_on_the_capture_floor_and_inverts():
    up = up_rotation(np.array([0.3, 0.9, -0.2]))
    s, floor = 1.7, 0.4
    pose = Pose(0.8, np.array([1.5, floor - FLOOR_Y * s, -0.7]), s, up)
    m = np.random.default_rng(0).uniform(-0.9, 0.9, (50, 3))
    m[:, 1] = FLOOR_Y
    c = pose.to_capture(m)
    assert np.allclose((c @ up.T)[:, 1], floor)  # on the floor, in the up-turned frame
    back = np.linalg.solve(pose.matrix(), np.c_[c, np.ones(len(c))].T).T[:, :3]
    assert np.allclose(back, m, atol=1e-9)
    # distances scale by s: the yaw is a rotation
    assert np.isclose(np.linalg.norm(c[0] - c[1]), s * np.linalg.norm(m[0] - m[1]))


def test_yaw_hypotheses_put_the_model_x_axis_on_the_footprint_long_side():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(4000, 3)) * [1.0, 0.3, 0.2]  # long along model x
    for yaw in (0.3, 2.0, -1.2):
        turned = pts @ yaw_matrix(yaw).T
        hyps = yaw_hypotheses(turned)
        assert len(hyps) == YAW_HYPOTHESES
        # the true yaw is one of the hypotheses up to a half turn (the footprint's axis has no front)
        err = np.abs((hyps[:, None] - np.array([yaw, yaw + np.pi])[None] + np.pi) % (2 * np.pi) - np.pi).min()
        assert err < np.deg2rad(3)


class TwoBoxes(torch.nn.Module):
    """A conditional SDF with a unit gradient, like a trained decoder's ``(latent (n, d), xyz
    (n, 3)) -> (n,)``: a seat-like box and a back-like box (an L in side view, so its yaw is
    identifiable), standing on the floor, their sizes scaled by ``exp(latent[:, :2])``."""

    def forward(self, latent, xyz):
        def box(centre, half):
            q = (xyz - centre).abs() - half
            return q.clamp(min=0).norm(dim=1) + q.max(dim=1).values.clamp(max=0)

        a, b = latent[:, :1].exp(), latent[:, 1:2].exp()
        seat = box(xyz.new_tensor([0.0, FLOOR_Y + 0.25, 0.0]) * torch.ones_like(xyz),
                   torch.cat([0.4 * a, 0.25 * torch.ones_like(a), 0.35 * a], 1))
        back = box(xyz.new_tensor([0.0, FLOOR_Y + 0.7, -0.3]) * torch.ones_like(xyz),
                   torch.cat([0.4 * a, 0.7 * b, 0.05 * torch.ones_like(a)], 1))
        return torch.minimum(seat, back)


def _moved_two_boxes(truth_code: torch.Tensor, s: float, floor: float, yaw_deg: float,
                     decoder: TwoBoxes | None = None):
    """Rows on and near ``decoder``'s field (default a ``TwoBoxes``) under ``truth_code``, moved by
    ``yaw_deg``, a shift of (1.2, *, -0.6) and scale ``s`` onto a floor at ``floor``, the
    constraints' targets in capture units: ``(decoder, true Pose, capture points (n, 3),
    Constraints)``."""
    decoder = TwoBoxes() if decoder is None else decoder
    rng = np.random.default_rng(0)
    m_pts = rng.uniform(-0.9, 0.9, (20000, 3))
    with torch.no_grad():
        d = decoder(truth_code.expand(len(m_pts), -1), torch.as_tensor(m_pts, dtype=torch.float32)).numpy()
    m_pts, target = m_pts[np.abs(d) < 0.05], d[np.abs(d) < 0.05].astype(np.float64)
    true = Pose(np.deg2rad(yaw_deg), np.array([1.2, floor - FLOOR_Y * s, -0.6]), s)
    c_pts = true.to_capture(m_pts)
    return decoder, true, c_pts, Constraints(c_pts, target * s, np.full(len(c_pts), np.inf), np.zeros(len(c_pts), bool))


def test_fit_pose_recovers_a_moved_scaled_copy_of_a_known_field():
    """Rows on and near the surface of ``TwoBoxes`` under a code, moved into a capture frame by
    yaw 35 degrees, a shift of (1.2, *, -0.6) and scale 1.6 (floor at 0.25), targets in capture
    units. From a scale guess 20 % off, the footprint's yaw starts and three candidate codes, the
    fit finds the pose: yaw within 2 degrees, scale within 2 %, shift within 2 % of the size, and
    the field it fits agrees with the moved truth; ``progress`` hears every step."""
    s, floor = 1.6, 0.25
    decoder, true, c_pts, cons = _moved_two_boxes(torch.tensor([0.1, -0.2]), s, floor, 35.0)
    target = cons.target / s
    cfg = InferConfig(iters=200, batch=2048, starts=4, code_reg=0.0)
    codes = torch.tensor([[0.0, 0.0], [0.3, 0.3], [-0.3, 0.2]])
    on = np.abs(target) < 0.01
    starts = pose_starts(decoder, codes, cons, floor, yaw_hypotheses(c_pts[on]), c_pts[on][:, [0, 2]].mean(0),
                         1.2 * s, cfg)
    calls = []
    code, pose, stats = fit_pose(decoder, cons, floor, starts, 1.2 * s, cfg, lambda *c: calls.append(c))
    assert [c[:2] for c in calls] == [(it, cfg.iters) for it in range(1, cfg.iters + 1)]  # a progress bar's feed
    assert np.isfinite([c[2] for c in calls]).all() and calls[-1][2] < calls[0][2]
    yaw_err = abs((pose.yaw - true.yaw + np.pi) % (2 * np.pi) - np.pi)
    assert yaw_err < np.deg2rad(2), np.rad2deg(yaw_err)
    assert abs(pose.scale / s - 1) < 0.02, pose
    assert np.linalg.norm(pose.shift - true.shift) < 0.02 * s, pose
    assert np.isclose(pose.shift[1], floor - FLOOR_Y * pose.scale)
    back = np.linalg.solve(pose.matrix(), np.c_[c_pts, np.ones(len(c_pts))].T).T[:, :3]
    with torch.no_grad():
        fitted = pose.scale * decoder(code.expand(len(back), -1), torch.as_tensor(back, dtype=torch.float32)).numpy()
    assert np.median(np.abs(fitted - target * s)) < 0.005 * s
    assert stats["starts"] == 4 and stats["kept"] == cfg.pose_keep and 0 <= stats["kept_start"] < stats["searched"]


class CountedTwoBoxes(TwoBoxes):
    """``TwoBoxes`` that records the rows of every forward taken with gradients (a fit's steps)."""

    def __init__(self):
        super().__init__()
        self.step_rows = []

    def forward(self, latent, xyz):
        if torch.is_grad_enabled():
            self.step_rows.append(len(xyz))
        return super().forward(latent, xyz)


def test_fit_pose_keeps_its_best_starts_after_pose_keep_at_each_with_its_rows():
    """With ``pose_keep_at`` 0.5 and ``pose_keep`` 1 the moved copy is found within the same
    tolerances, while the steps after the half cost a quarter of the ones before (4 starts
    sharing 1024 rows: 256 each, and the one kept keeps its 256)."""
    s, floor = 1.6, 0.25
    decoder, true, c_pts, cons = _moved_two_boxes(torch.tensor([0.1, -0.2]), s, floor, 35.0, CountedTwoBoxes())
    target = cons.target / s
    cfg = InferConfig(iters=200, batch=1024, starts=4, code_reg=0.0, pose_keep_at=0.5, pose_keep=1)
    on = np.abs(target) < 0.01
    starts = pose_starts(decoder, torch.tensor([[0.0, 0.0], [0.3, 0.3], [-0.3, 0.2]]), cons, floor,
                         yaw_hypotheses(c_pts[on]), c_pts[on][:, [0, 2]].mean(0), 1.2 * s, cfg)
    decoder.step_rows.clear()
    code, pose, stats = fit_pose(decoder, cons, floor, starts, 1.2 * s, cfg)
    assert len(decoder.step_rows) == cfg.iters
    assert decoder.step_rows[cfg.iters // 2 - 1] == 1024 and set(decoder.step_rows[cfg.iters // 2:]) == {256}
    assert stats["kept"] == 1 and len(stats["losses"]) == 1 and 0 <= stats["kept_start"] < stats["searched"]
    yaw_err = abs((pose.yaw - true.yaw + np.pi) % (2 * np.pi) - np.pi)
    assert yaw_err < np.deg2rad(2) and abs(pose.scale / s - 1) < 0.02, pose
    assert np.linalg.norm(pose.shift - true.shift) < 0.02 * s, pose


def test_coarse_start_scoring_rescores_the_coarse_best_exactly_and_keeps_the_same_best_start():
    """With ``pose_start_coarse_rows``, the rescored hypotheses carry exactly their loss on all
    ``pose_start_rows`` rows (the coarse rows are a prefix of the same seeded draw), the rest rank
    after them, and the best start is the full scoring's: the true code at the yaw hypothesis
    nearest the true yaw. Coarse rows at or above ``pose_start_rows`` are the full scoring."""
    truth = torch.tensor([0.1, -0.2])
    s, floor = 1.6, 0.25
    decoder, true, c_pts, cons = _moved_two_boxes(truth, s, floor, 35.0)
    g = torch.Generator().manual_seed(3)
    codes = torch.cat([truth[None], 0.4 * torch.randn(29, 2, generator=g)])
    families = ["a", "b", "c"] * 10
    yaws = yaw_hypotheses(c_pts)
    centres = true.shift[[0, 2]][None] + np.array([[0.0, 0.0], [0.2, 0.1], [0.4, 0.2]])  # the true one first
    full_cfg = InferConfig(pose_start_rows=256, pose_start_coarse_rows=0, starts=4)
    coarse_cfg = InferConfig(pose_start_rows=256, pose_start_coarse_rows=32, starts=4)
    args = (decoder, codes, cons, floor, yaws, centres, s)
    full = start_scores(*args, full_cfg, families, 8)
    mixed = start_scores(*args, coarse_cfg, families, 8)
    assert full.shape == mixed.shape == (len(yaws) * len(centres), len(codes))
    same = torch.isclose(mixed, full, rtol=1e-5, atol=1e-7)
    # the rescored set: 4 x 8 overall, 4 x ceil(8 / 12) per yaw, 4 per family, overlapping
    assert 4 * 8 <= int(same.sum()) <= 4 * 8 + 4 * len(yaws) + 4 * 3
    assert float(mixed[~same].min()) > float(mixed[same].max())  # the rest rank after every rescored one
    assert int(full.argmin()) == int(mixed.argmin())
    best_yaw = yaws[int(full.argmin()) // (len(centres) * len(codes))]
    assert abs((best_yaw - true.yaw + np.pi) % (2 * np.pi) - np.pi) < np.pi / len(yaws) + 1e-9
    assert int(full.argmin()) % len(codes) == 0  # the true code
    for a, b in zip(pose_starts(*args, full_cfg, families, 8), pose_starts(*args, coarse_cfg, families, 8)):
        assert torch.equal(a[0], b[0])  # the same first start
    at_full = InferConfig(pose_start_rows=256, pose_start_coarse_rows=256, starts=4)
    assert torch.equal(start_scores(*args, at_full, families, 8), full)


@pytest.mark.parametrize("s", [2.5, 1000.0])
def test_reconstruct_writes_the_mesh_in_the_clouds_own_frame_with_no_pose_flag(tiny_run, tiny_dataset, tmp_path, s):
    """``sdfnet reconstruct RUN CLOUD --viewpoint V``, no other flag: a scan of a training mesh
    moved 3 units away, turned 100 degrees and scaled 2.5x, or 1000x (a capture in millimetres),
    +y up, which ``--pose given`` refuses (not in the model's frame), comes back as a mesh around
    the moved cloud, with the 4x4 transform and its scale in ``--json``; misplaced pose flags are
    one-line errors."""
    import json

    from conftest import assert_user_error, run_cli
    from sdfnet.data.dataset import read_manifest
    from sdfnet.io import load_mesh, write_cloud
    from sdfnet.sensing.scan import scan_mesh
    from sdfnet.config import ScanConfig

    shape = [s for s in read_manifest(tiny_dataset)["shapes"] if s["split"] == "train"][0]
    gt = load_mesh(tiny_dataset / shape["mesh"])
    vp = np.array([1.6, 1.2, 2.0])
    cloud = scan_mesh(gt, vp, ScanConfig(points=1500, seed=0))
    floor = 0.4 * s
    moved = Pose(np.deg2rad(100), np.array([3.0 * s, floor - FLOOR_Y * s, -1.0 * s]), s)
    path = tmp_path / "moved.ply"
    write_cloud(path, moved.to_capture(cloud))
    out = tmp_path / "rec.ply"
    flags = ["--viewpoint", ",".join(map(str, moved.to_capture(vp[None])[0])), "--pose-iters", "80",
             "--resolution", "24", "--adapt-iters", "0"]
    given = ("--pose", "given")
    assert_user_error(run_cli("reconstruct", tiny_run, path, "--out", out, *given, *flags), "far outside the dataset frame")
    assert_user_error(run_cli("reconstruct", tiny_run, path, "--out", out, *given, "--up", "0,1,0", *flags), "--pose auto")
    assert not out.exists()
    p = run_cli("reconstruct", tiny_run, path, "--out", out, "--json", *flags)
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout)
    m = np.array(rep["pose"]["transform"])
    assert m.shape == (4, 4) and np.allclose(m[3], [0, 0, 0, 1])
    assert np.isclose(abs(np.linalg.det(m[:3, :3])) ** (1 / 3), rep["pose"]["scale"])
    assert 0.5 * s < rep["pose"]["scale"] < 2 * s  # a tiny model: the size within 2x, in the cloud's units
    mesh = load_mesh(out)
    lo, hi = moved.to_capture(cloud).min(0), moved.to_capture(cloud).max(0)
    # the mesh stands where the cloud is, in its frame: its centre within the cloud's box grown by its size
    centre = mesh.vertices.mean(0)
    assert ((centre > lo - (hi - lo)) & (centre < hi + (hi - lo))).all(), (centre, lo, hi)
    # the model's floor lands on the cloud's lowest point (no --floor given), up to the float32 cloud
    assert abs((m @ [0.0, FLOOR_Y, 0.0, 1.0])[1] - moved.to_capture(cloud)[:, 1].min()) < 1e-5 * s


class TwoBoxesDecoder(TwoBoxes):
    """``TwoBoxes`` with one (unused) parameter, so the fit finds its device like a trained decoder's."""

    def __init__(self):
        super().__init__()
        self.anchor = torch.nn.Parameter(torch.zeros(1))


def _two_boxes_mesh(code):
    """The ``TwoBoxes`` shape of ``code (2,)`` as a triangle mesh (two overlapping boxes)."""
    import trimesh

    a, b = np.exp(code)
    seat = trimesh.creation.box([0.8 * a, 0.5, 0.7 * a])
    seat.apply_translation([0.0, FLOOR_Y + 0.25, 0.0])
    back = trimesh.creation.box([0.8 * a, 1.4 * b, 0.1])
    back.apply_translation([0.0, FLOOR_Y + 0.7, -0.3])
    return trimesh.util.concatenate([seat, back])


@pytest.mark.parametrize("lying", [False, True], ids=["standing", "on-its-side"])
def test_an_object_on_its_side_is_fitted_without_a_crash_and_warned_about(lying):
    """``reconstruct_posed`` with the exact ``TwoBoxes`` field as the prior: a standing copy,
    moved and scaled, fits to a surface residual far under ``POOR_FIT_RESIDUAL`` with no
    warning; the same shape lying on its side (no code stands like that) still gives a mesh and
    pose, with the poor-fit warning."""
    import trimesh

    from sdfnet.config import ExtractConfig, ScanConfig
    from sdfnet.pipelines.posed import POOR_FIT_RESIDUAL, reconstruct_posed
    from sdfnet.sensing.scan import scan_mesh

    model = _two_boxes_model()
    mesh = _two_boxes_mesh(np.array([0.1, -0.1]))
    if lying:
        mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
        mesh.apply_translation([0.0, FLOOR_Y - mesh.bounds[0, 1], 0.0])
    placed = Pose(0.7, np.array([1.0, 0.3 - FLOOR_Y * 1.5, -2.0]), 1.5)
    vp = np.array([1.5, 1.2, 2.2])
    cloud = placed.to_capture(scan_mesh(mesh, vp, ScanConfig(points=1500, seed=0)))
    res, info = reconstruct_posed(model, cloud, placed.to_capture(vp[None])[0], np.array([0.0, 1.0, 0.0]),
                                  InferConfig(pose_iters=300, adapt_iters=0), ExtractConfig(resolution=32), floor=0.3)
    assert len(res.faces) > 0 and np.isfinite(info["pose"]["transform"]).all()
    poor = [w for w in info["warnings"] if "fits poorly" in w]
    if lying:
        assert info["pose"]["surface_residual"] > POOR_FIT_RESIDUAL and len(poor) == 1, info["warnings"]
    else:
        assert info["pose"]["surface_residual"] < 0.2 * POOR_FIT_RESIDUAL and not poor, info["warnings"]
        assert abs(info["pose"]["scale"] / 1.5 - 1) < 0.05


def test_training_stores_each_shapes_height_and_posed_starts_use_it(tiny_run, tiny_dataset):
    """The checkpoint holds each training shape's height above the floor, read from its samples:
    never above the mesh's true top (a sample's y - |sdf| is a lower bound of it) and within
    0.03 below it; a family's subset follows ``start_codes``; a checkpoint without heights loads
    with None (the probe's fallback)."""
    from sdfnet.data.dataset import read_manifest
    from sdfnet.io import load_mesh
    from sdfnet.prior.model import TrainedModel, load_checkpoint

    model = TrainedModel.load(tiny_run, "cpu")
    manifest = {s["id"]: s for s in read_manifest(tiny_dataset)["shapes"]}
    tops = np.array([load_mesh(tiny_dataset / manifest[i]["mesh"]).bounds[1, 1] - FLOOR_Y for i in model.shape_ids])
    assert model.heights.shape == (len(model.codes),)
    assert (model.heights <= tops + 1e-5).all() and (model.heights > tops - 0.03).all(), (model.heights, tops)
    fam = model.families[0]
    codes, _ = model.start_codes(fam)
    assert np.array_equal(model.start_heights(fam), model.heights[[f == fam for f in model.families]])
    assert len(model.start_heights(fam)) == len(codes)
    state = load_checkpoint(tiny_run)
    del state["heights"]
    assert TrainedModel.from_state(state).heights is None
    state["heights"] = torch.ones(len(model.codes) + 1)
    with pytest.raises(SdfnetError, match="heights do not match"):
        TrainedModel.from_state(state)



def test_representative_codes_take_one_code_of_each_cluster_in_each_familys_share():
    """Two families of 60 and 30 codes, each in tight clusters (3 and 2, spread 1e-3 about
    centres 10 apart): asked for 5 codes, each family gets its share (60/90 and 30/90 of 5,
    rounded: 3 and 2), one code of each of its clusters (k-means++ seeds far apart, and Lloyd's
    step keeps them there), the same indices for the same seed; 0, or more than there are, gives
    every code."""
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(5, 8)) * 10
    cluster = np.r_[np.repeat([0, 1, 2], 20), np.repeat([3, 4], 15)]
    codes = torch.as_tensor(centres[cluster] + 1e-3 * rng.normal(size=(90, 8)), dtype=torch.float32)
    families = ["chair"] * 60 + ["mug"] * 30
    keep = representative_codes(codes, families, 5, seed=3)
    assert sorted(cluster[keep]) == [0, 1, 2, 3, 4]
    assert np.array_equal(keep, representative_codes(codes, families, 5, seed=3))
    assert np.array_equal(representative_codes(codes, families, 0), np.arange(90))
    assert np.array_equal(representative_codes(codes, families, 90), np.arange(90))
    assert len(representative_codes(codes, families, 1)) == 2  # at least one code a family


def test_the_pose_search_scores_a_subset_of_codes_with_their_own_heights(tiny_run):
    """``--pose-start-codes N``: ``search_codes`` keeps N of the training codes and the heights
    of those very codes, so the scale each start is scored at is its own shape's."""
    from sdfnet.pipelines.posed import search_codes
    from sdfnet.prior.model import TrainedModel

    model = TrainedModel.load(tiny_run, "cpu")
    n = len(model.codes)
    codes, families, heights = search_codes(model, InferConfig(pose_start_codes=n - 2))
    assert len(codes) == len(families) == len(heights) < n
    for z, f, h in zip(codes, families, heights):
        i = int((model.codes - z).norm(dim=1).argmin())
        assert model.families[i] == f and h == model.heights[i]
    every = search_codes(model, InferConfig())
    assert len(every[0]) == n and np.array_equal(every[2], model.heights)


def _two_boxes_model():
    from sdfnet.config import ModelConfig, TrainConfig
    from sdfnet.prior.model import TrainedModel

    codes = torch.tensor([[0.0, 0.0], [0.2, -0.2], [-0.2, 0.1], [0.1, 0.3]])
    return TrainedModel(TwoBoxesDecoder(), codes, ["a", "b", "c", "d"], ["box"] * 4, ModelConfig(latent_dim=2),
                        TrainConfig(clamp=0.1))


def test_a_second_object_in_a_posed_cloud_is_dropped_with_a_warning_and_the_refit_keeps_the_fit():
    """Two two-box shapes side by side in one cloud: the larger is fitted (its scale found), the
    other named in a warning; ``pose_refit_iters`` runs the second round in the fitted pose's
    frame and keeps a fit as good (the exact prior: residual near zero)."""
    import trimesh

    from sdfnet.config import ExtractConfig, ScanConfig
    from sdfnet.pipelines.posed import POOR_FIT_RESIDUAL, reconstruct_posed
    from sdfnet.sensing.scan import scan_mesh

    big = _two_boxes_mesh(np.array([0.1, -0.1]))
    small = _two_boxes_mesh(np.array([-0.3, -0.3]))
    small.apply_scale([0.6, 1.0, 0.6])
    small.apply_translation([2.2, 0.0, 0.4])
    vp = np.array([1.5, 1.4, 3.2])
    cloud = scan_mesh(trimesh.util.concatenate([big, small]), vp, ScanConfig(points=3000, seed=0))
    placed = Pose(-0.4, np.array([0.5, 0.2 - FLOOR_Y * 1.3, 1.0]), 1.3)
    res, info = reconstruct_posed(_two_boxes_model(), placed.to_capture(cloud), placed.to_capture(vp[None])[0],
                                  np.array([0.0, 1.0, 0.0]), InferConfig(pose_iters=300, adapt_iters=0, pose_refit_iters=30),
                                  ExtractConfig(resolution=32), floor=0.2)
    assert any(w.startswith("2 objects in view") for w in info["warnings"]), info["warnings"]
    assert info["points_used"] < 0.9 * len(cloud)
    assert abs(info["pose"]["scale"] / 1.3 - 1) < 0.05 and "refit" in info["pose"]
    assert info["pose"]["surface_residual"] < 0.2 * POOR_FIT_RESIDUAL and "refit" in info["seconds"]


def _two_box_rows(code: torch.Tensor, keep=lambda m: np.ones(len(m), bool)) -> Constraints:
    """Rows within 0.03 of ``TwoBoxes``' surface under ``code`` (the model's frame is the capture's:
    scale 1, floor at ``FLOOR_Y``), those ``keep(points)`` selects, with their exact targets."""
    rng = np.random.default_rng(3)
    m = rng.uniform(-0.9, 0.9, (60000, 3))
    with torch.no_grad():
        d = TwoBoxes()(code.expand(len(m), -1), torch.as_tensor(m, dtype=torch.float32)).numpy().astype(np.float64)
    sel = (np.abs(d) < 0.03) & keep(m)
    return Constraints(m[sel], d[sel], np.full(sel.sum(), np.inf), np.zeros(sel.sum(), bool))


def test_scale_interval_is_narrow_with_the_whole_object_in_view_and_wide_with_one_face_only():
    """All round the object its size is fixed: the interval hugs the true scale. The middle of
    one face alone (its top, sides and floor edge out of view) fits any larger copy moved back,
    so the interval reaches the profile's upper end; a copy smaller than the patch cannot hold it,
    so the lower end stays near the truth."""
    from sdfnet.fit.pose import SCALE_PROFILE, scale_interval

    code = torch.zeros(2)
    truth = Pose(0.0, np.array([0.0, 0.0, 0.0]), 1.0)  # the model's floor FLOOR_Y where it is
    cfg = InferConfig(clamp=0.1)
    lo, hi = scale_interval(TwoBoxes(), code, truth, _two_box_rows(code), FLOOR_Y, cfg)
    assert lo <= 1.0 <= hi and hi / lo < 1.2, (lo, hi)
    # the seat's front face (z = 0.35), its middle: |x| < 0.25 of the 0.4 half-width, below 0.3 of its 0.5 height
    face = _two_box_rows(code, lambda m: (m[:, 2] > 0.3) & (np.abs(m[:, 0]) < 0.25) & (m[:, 1] < FLOOR_Y + 0.3)
                         & (m[:, 1] > FLOOR_Y + 0.05))
    lo, hi = scale_interval(TwoBoxes(), code, truth, face, FLOOR_Y, cfg)
    assert lo <= 1.0 and hi >= 0.9 * SCALE_PROFILE[-1] and hi / lo > 1.8, (lo, hi)


def test_the_second_round_scores_a_grid_of_places_around_the_fitted_one():
    """``refit_places``: the fitted place first, then the 8 others of a 3 x 3 grid whose step is
    ``REFIT_PLACE_STEP`` model units times the fitted scale (exact: sums of float64 offsets)."""
    from sdfnet.fit.pose import REFIT_PLACE_STEP, refit_places

    pose = Pose(0.3, np.array([1.0, -0.5, -2.0]), 1.7)
    places = refit_places(pose)
    assert places.shape == (9, 2) and np.array_equal(places[0], [1.0, -2.0])
    steps = (places - places[0]) / (REFIT_PLACE_STEP * 1.7)
    assert np.allclose(np.sort(np.abs(steps).max(1)), [0] + [1] * 8, atol=1e-12)
    assert len({tuple(np.round(s).astype(int)) for s in steps}) == 9
