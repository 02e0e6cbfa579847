import hashlib

import numpy as np
import pytest
import trimesh

from sdfnet.data import Recipe, generate_dataset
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
