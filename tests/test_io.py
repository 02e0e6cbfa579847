"""sdfnet/io.py: clouds written and read back, file modes under a umask, output checks."""

import os
import stat

import numpy as np
import pytest

from sdfnet.errors import SdfnetError
from sdfnet.io import (atomic_path, check_outputs, check_writable, load_cloud, load_mesh, write_cloud, write_json,
                          write_mesh)

# write_cloud stores PLY coordinates as float32: rounding to nearest changes each value by at
# most 2^-24 of its magnitude (half an ulp). A unit normal rounded so, then renormalised in
# float64, moves by at most 2^-24 (rounding) + sqrt(3) 2^-24 (the norm's change): 3 x 2^-24 covers it.
F32_HALF_ULP = 2.0 ** -24


def _cloud(n=200, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.9, 0.9, (n, 3))
    nrm = rng.normal(size=(n, 3))
    return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def test_ply_round_trips_normals_within_float32(tmp_path):
    pts, nrm = _cloud()
    path = tmp_path / "c.ply"
    write_cloud(path, pts, nrm)
    header = path.read_bytes().split(b"end_header")[0].decode("ascii")
    assert all(f"property float {k}" in header for k in ("nx", "ny", "nz"))
    p2, n2 = load_cloud(path)
    assert p2.shape == pts.shape and n2 is not None and n2.shape == nrm.shape
    assert (np.abs(p2 - pts) <= F32_HALF_ULP * np.abs(pts)).all()
    assert np.abs(n2 - nrm).max() <= 3 * F32_HALF_ULP
    assert np.allclose(np.linalg.norm(n2, axis=1), 1.0, atol=1e-15, rtol=0)

    # normals of any length are written as given and come back unit length
    write_cloud(path, pts, 5.0 * nrm)
    assert np.abs(load_cloud(path)[1] - nrm).max() <= 3 * F32_HALF_ULP


def test_ply_without_normals_gives_no_normals(tmp_path):
    pts, _ = _cloud()
    path = tmp_path / "c.ply"
    write_cloud(path, pts)
    assert b"nx" not in path.read_bytes().split(b"end_header")[0]
    p2, n2 = load_cloud(path)
    assert n2 is None and (np.abs(p2 - pts) <= F32_HALF_ULP * np.abs(pts)).all()


def _xyzrgb(path, pts, seed=1):
    rgb = np.random.default_rng(seed).integers(0, 256, size=(len(pts), 3))
    assert (rgb.sum(1) > 0).all()  # no black point: a zero "normal" is refused (tested below)
    with open(path, "w") as f:
        for p, c in zip(pts, rgb):
            f.write(f"{p[0]:.9g} {p[1]:.9g} {p[2]:.9g} {c[0]} {c[1]} {c[2]}\n")
    return rgb


def test_xyzrgb_colours_are_ignored_with_a_note_unless_asked_for(tmp_path):
    pts, _ = _cloud()
    path = tmp_path / "c.xyz"
    rgb = _xyzrgb(path, pts)
    notes = []
    p2, n2 = load_cloud(path, notes=notes)
    assert n2 is None
    assert np.abs(p2 - pts).max() <= 1e-9  # 9 significant digits of values below 1
    assert len(notes) == 1 and str(path) in notes[0] and "4-6" in notes[0] and "--column-normals" in notes[0]
    assert load_cloud(path)[1] is None  # no list given: still no normals, and no error

    notes = []
    p3, n3 = load_cloud(path, column_normals=True, notes=notes)
    assert notes == [] and np.array_equal(p3, p2)
    assert np.allclose(n3, rgb / np.linalg.norm(rgb, axis=1, keepdims=True), atol=1e-15, rtol=0)


def test_column_normals_on_a_three_column_file_is_a_user_error(tmp_path):
    pts, _ = _cloud(20)
    path = tmp_path / "c.xyz"
    write_cloud(path, pts)
    notes = []
    assert load_cloud(path, notes=notes)[1] is None and notes == []  # nothing was ignored
    with pytest.raises(SdfnetError, match="columns 4-6.*3 columns"):
        load_cloud(path, column_normals=True)
    # and a zero-length normal column (a black point, read as a normal) is refused, not divided by
    arr = np.hstack([pts, np.ones_like(pts)])
    arr[3, 3:] = 0
    np.savetxt(path, arr)
    with pytest.raises(SdfnetError, match="1 normal.*zero length"):
        load_cloud(path, column_normals=True)


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002], ids=oct)
def test_written_files_get_the_mode_the_umask_gives(tmp_path, umask):
    old = os.umask(umask)
    try:
        with atomic_path(tmp_path / "raw.bin") as tmp:
            tmp.write_bytes(b"x")
        write_json(tmp_path / "a.json", {"a": 1})
        write_mesh(tmp_path / "m.ply", np.eye(3), np.array([[0, 1, 2]]))
        write_cloud(tmp_path / "c.xyz", np.eye(3))
        # replacing an existing file gives the new file the umask's mode, not the old file's
        (tmp_path / "old.json").write_text("{}")
        os.chmod(tmp_path / "old.json", 0o600 if umask != 0o077 else 0o644)
        write_json(tmp_path / "old.json", {"b": 2})
    finally:
        os.umask(old)
    want = 0o666 & ~umask
    for name in ("raw.bin", "a.json", "m.ply", "c.xyz", "old.json"):
        assert stat.S_IMODE(os.stat(tmp_path / name).st_mode) == want, (name, oct(want))
    assert (tmp_path / "raw.bin").read_bytes() == b"x" and len(load_mesh(tmp_path / "m.ply").faces) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "c.xyz", "m.ply", "old.json", "raw.bin"]


def test_a_failed_atomic_write_leaves_nothing_and_keeps_the_old_file(tmp_path):
    target = tmp_path / "r.json"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    write_json(target, {"v": 1})
    with pytest.raises(TypeError):
        write_json(target, {"v": object()})  # not serialisable: fails inside the block
    assert target.read_text() == '{\n  "v": 1\n}\n' and list(tmp_path.iterdir()) == [target]


def _listing(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_check_outputs_refuses_an_input_by_any_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    inp = tmp_path / "scan.ply"
    write_cloud(inp, np.eye(3))
    (tmp_path / "sub").mkdir()
    (tmp_path / "link.ply").symlink_to(inp)
    (tmp_path / "dirlink").symlink_to(tmp_path, target_is_directory=True)
    before = _listing(tmp_path)
    same = [inp, "scan.ply", "./scan.ply", "sub/../scan.ply", "nowhere/../scan.ply",  # `..`, also past
            tmp_path / "link.ply", "dirlink/scan.ply"]                                # a missing folder; links
    for out in same:
        with pytest.raises(SdfnetError, match="would overwrite the input"):
            check_outputs([out], [inp])
        with pytest.raises(SdfnetError, match="would overwrite the input"):
            check_outputs([None, "fine.ply", out], ["other.ply", None, "link.ply"])  # input named by the link
    # a different file, in the same folder or a new one, passes; None entries are skipped
    check_outputs(["scan2.ply", "new/deeper/out.ply", None], [inp, None])
    assert _listing(tmp_path) == before  # neither refusing nor passing created anything


def test_check_writable_refuses_a_path_under_a_file_and_creates_nothing(tmp_path):
    f = tmp_path / "plain.txt"
    f.write_text("x")
    before = _listing(tmp_path)
    for out in (f / "out.ply", f / "deeper" / "out.ply"):
        with pytest.raises(SdfnetError, match="plain.txt is not a folder"):
            check_writable(out)
        with pytest.raises(SdfnetError, match="not a folder"):
            check_outputs([out], [])  # check_outputs probes too
    check_writable(tmp_path / "a" / "b" / "out.ply")  # a missing folder under a real one: fine
    assert _listing(tmp_path) == before and f.read_text() == "x"
