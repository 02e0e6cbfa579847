import hashlib

import numpy as np
import pytest
import trimesh

from sdfnet.config import Recipe
from sdfnet.data import generate_dataset
from sdfnet.errors import SdfnetError
from sdfnet.shapes import FAMILIES, FLOOR_Y, make_shape, shape_seed


@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_family_shapes_are_watertight_connected_solids_in_frame(name):
    for i in range(4):
        s = make_shape(name, shape_seed(0, name, i), segments=24)
        m = trimesh.Trimesh(s.vertices, s.faces, process=False)
        assert m.is_watertight and m.is_winding_consistent
        assert m.volume > 0  # outward orientation
        assert len(m.split(only_watertight=False)) == 1
        assert np.abs(m.vertices).max() <= 0.92
        assert m.vertices[:, 1].min() == pytest.approx(FLOOR_Y, abs=1e-6)


# Every family at the test resolution, plus a few at the dataset default, over enough seeds to
# draw each family's structural choices: before the fix 15 of these 24 bottles and one shelf
# (#20, a collinear face where board, panel and back meet) were unclean.
_CLEAN_CASES = [(24, i) for i in range(24)] + [(48, i) for i in range(4)]
# Rounding a vertex to float32 (step <= 2^-24 for |x| < 1) moves it by up to sqrt(3) * 2^-25; a
# face whose height over its longest edge is below that may have been flattened or flipped by
# the rounding, so its area must exceed half its longest edge times that displacement.
_ROUNDING_SHIFT = np.sqrt(3) * 2.0**-25


@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_generated_meshes_are_clean_after_a_default_trimesh_load(name, tmp_path):
    for segments, i in _CLEAN_CASES:
        s = make_shape(name, shape_seed(0, name, i), segments=segments)
        case = f"{name} #{i} at {segments} segments"
        assert len(np.unique(s.vertices, axis=0)) == len(s.vertices), case
        path = tmp_path / f"{name}_{segments}_{i}.ply"
        trimesh.Trimesh(s.vertices, s.faces, process=False).export(path)
        m = trimesh.load(path)  # default processing merges coincident vertices
        assert len(m.vertices) == len(s.vertices) and len(m.faces) == len(s.faces), case
        longest = np.linalg.norm(m.triangles - np.roll(m.triangles, 1, axis=1), axis=2).max(axis=1)
        assert (m.area_faces > 0.5 * longest * _ROUNDING_SHIFT).all(), case
        assert m.is_watertight and m.is_winding_consistent and m.is_volume, case
        assert m.body_count == 1 and m.volume > 0, case


def test_make_shape_is_deterministic():
    for name in ("bottle", "shelf"):
        a, b = make_shape(name, 3, segments=24), make_shape(name, 3, segments=24)
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
        assert a.vertices.dtype == np.float64 and a.faces.dtype == np.int64


def test_families_have_discrete_structure():
    from sdfnet.shapes import Choice, Range

    for fam in FAMILIES.values():
        kinds = {type(p) for p in fam.params.values()}
        assert kinds == {Choice, Range}, fam.name


def test_generation_is_byte_identical(tmp_path):
    recipe = Recipe(families={"table": 2, "mug": 2}, seed=5, segments=24)
    generate_dataset(recipe, tmp_path / "a")
    generate_dataset(recipe, tmp_path / "b")
    for f in sorted((tmp_path / "a" / "meshes").iterdir()):
        a, b = f.read_bytes(), (tmp_path / "b" / "meshes" / f.name).read_bytes()
        assert hashlib.sha256(a).digest() == hashlib.sha256(b).digest()
    other = generate_dataset(Recipe(families={"table": 2}, seed=6, segments=24), tmp_path / "c")
    assert (tmp_path / "c" / "meshes" / "table_000.ply").read_bytes() != (tmp_path / "a" / "meshes" / "table_000.ply").read_bytes()
    assert other["shapes"][0]["split"] == "train" and other["shapes"][1]["split"] == "test"


def test_unknown_family_is_a_user_error():
    with pytest.raises(SdfnetError, match="unknown family 'sofa'"):
        make_shape("sofa", 0)
