import hashlib

import numpy as np
import pytest
import trimesh

from sdfnet.config import Recipe
from sdfnet.data.dataset import generate_dataset
from sdfnet.errors import SdfnetError
from sdfnet.shapes import FAMILIES, make_shape, shape_seed
from sdfnet.frame import CANONICAL_HEIGHT, FLOOR_Y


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
        lo, hi = m.bounds  # canonical: the box centred, as tall as CANONICAL_HEIGHT unless its footprint fills the frame
        assert (lo + hi)[[0, 2]] == pytest.approx([0, 0], abs=1e-6)
        assert hi[1] - lo[1] == pytest.approx(CANONICAL_HEIGHT, abs=1e-6) or max(hi[[0, 2]]) == pytest.approx(0.92, abs=1e-6)
        assert hi[1] - lo[1] <= CANONICAL_HEIGHT + 1e-6
        assert 0.08 < s.metres_per_unit * (hi[1] - lo[1]) < 2.0  # the real height, metres: a mug to a bookcase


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
    for name in sorted(FAMILIES):
        for stretch in (0.0, 0.2):
            a, b = (make_shape(name, 3, segments=24, stretch=stretch) for _ in range(2))
            assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces), name
            assert a.params == b.params, name
            assert a.vertices.dtype == np.float64 and a.faces.dtype == np.int64


def test_families_have_discrete_structure():
    from sdfnet.shapes import Choice, Range

    for fam in FAMILIES.values():
        kinds = {type(p) for p in fam.params.values()}
        assert kinds == {Choice, Range}, fam.name
        for name, spec in fam.params.items():
            assert spec.doc, f"{fam.name}.{name} has no doc"  # `sdfnet families` lists them


# The settings under which a choice takes effect (a drawer count only matters with drawers).
_CHOICE_CONTEXT = {
    ("chair", "leg_profile"): {"legs": 4}, ("chair", "stretchers"): {"legs": 4},
    ("chair", "slats"): {"back": "slats"}, ("chair", "rails"): {"back": "rails"},
    ("table", "leg_profile"): {"base": "legs4"}, ("table", "aprons"): {"base": "legs4"},
    ("table", "stretchers"): {"base": "legs4"},
    ("mug", "handle"): {"kind": "mug"}, ("mug", "handle_shape"): {"kind": "mug", "handle": True},
    ("shelf", "bins"): {"bottom": "open"}, ("shelf", "door_leaves"): {"bottom": "doors"},
    ("shelf", "drawers"): {"bottom": "drawers"},
    ("cabinet", "door_leaves"): {"fronts": "doors"}, ("cabinet", "drawers"): {"fronts": "drawers"},
}


@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_every_choice_option_changes_the_geometry(name):
    """Each option of each structural choice, set on a valid draw (in the context where it
    matters), builds one connected solid whose volume differs from every other option's."""
    from sdfnet.shapes import Choice

    fam = FAMILIES[name]
    base = make_shape(name, 0, segments=24).params
    for key, spec in fam.params.items():
        if not isinstance(spec, Choice):
            continue
        volumes = []
        for option in spec.options:
            params = {**base, **_CHOICE_CONTEXT.get((name, key), {}), key: option}
            solid = fam.build(params, 24)
            assert len(solid.decompose()) == 1, (name, key, option)
            volumes.append(solid.volume())
        v = np.array(volumes)
        gaps = np.abs(v[:, None] - v[None, :]) + np.eye(len(v))
        assert gaps.min() > 1e-9 * v.max(), (name, key, dict(zip(spec.options, volumes)))


@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_stretch_scales_the_draw_it_follows(name):
    """stretch = 0 is the unstretched shape byte for byte; stretch > 0 draws the same params
    (its factors come after them) and scales the bounding box by the recorded factors."""
    seed = shape_seed(0, name, 5)
    plain = make_shape(name, seed, segments=24)
    zero = make_shape(name, seed, segments=24, stretch=0.0)
    assert "stretch" not in plain.params and "stretch" not in zero.params
    assert plain.vertices.tobytes() == zero.vertices.tobytes() and plain.faces.tobytes() == zero.faces.tobytes()
    s = make_shape(name, seed, segments=24, stretch=0.25)
    factors = s.params["stretch"]
    assert len(factors) == 3 and all(type(f) is float and np.exp(-0.25) <= f <= np.exp(0.25) for f in factors)
    params = {k: v for k, v in s.params.items() if k != "stretch"}
    if s.draws == 1 and plain.draws == 1:
        assert params == plain.params
    m = FAMILIES[name].build(params, 24).rotate((-90.0, 0.0, 0.0)).to_mesh()  # the unstretched draw, y up
    extent = np.ptp(np.asarray(m.vert_properties)[:, :3], axis=0) * factors
    # the canonical frame then scales all three alike; float32 rounding and the debris simplify
    # move vertices by < 1e-6
    got = np.ptp(s.vertices, axis=0)
    np.testing.assert_allclose(got / got[1], extent / extent[1], rtol=0, atol=1e-5)
    with pytest.raises(SdfnetError, match="stretch"):
        make_shape(name, seed, stretch=-0.1)


@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_sweep_most_draws_are_valid(name):
    """20 more seeds (another dataset seed) at 24 segments: every shape builds, almost always at
    the first draw (measured over 100 seeds x 24 and 48 segments: <= 1.01 draws on average)."""
    draws = [make_shape(name, shape_seed(1, name, i), segments=24).draws for i in range(20)]
    assert np.mean(draws) <= 1.25, draws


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


def test_a_weighted_choice_draws_its_options_at_their_weights():
    """``Choice(weights=...)``: 20 000 draws land on each option at its weight within 5 binomial
    standard deviations; an unweighted Choice still makes exactly one integer draw (so families
    without weights build the same shapes as before weights existed); bad weights are refused."""
    from sdfnet.shapes import Choice

    n, weights = 20_000, (0.5, 0.25, 0.25)
    rng = np.random.default_rng(0)
    draws = [Choice(("a", "b", "c"), weights=weights).draw(rng) for _ in range(n)]
    for option, w in zip("abc", weights):
        assert abs(draws.count(option) / n - w) < 5 * np.sqrt(w * (1 - w) / n), option
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    assert [Choice((1, 2, 3)).draw(a) for _ in range(50)] == [(1, 2, 3)[int(b.integers(3))] for _ in range(50)]
    assert Choice((True, False), weights=(0.9, 0.1)).describe() == "{True (90%), False (10%)}"
    for bad in [(0.5, 0.6), (1.0,), (1.2, -0.2)]:
        with pytest.raises(ValueError, match="weights"):
            Choice((True, False), weights=bad)


def test_nearly_every_generated_mug_has_a_handle():
    """Real mugs and cups have handles (tools/bench/real_objects.py: all five): the family draws one
    on 90 % of them, within 5 binomial standard deviations (about 0.12 over the ~150 cups and
    mugs among 200 draws)."""
    shapes = [make_shape("mug", shape_seed(1, "mug", i), 12).params for i in range(200)]
    cups_and_mugs = [p for p in shapes if p["kind"] != "bowl"]
    share = np.mean([p["handle"] for p in cups_and_mugs])
    assert abs(share - 0.9) < 5 * np.sqrt(0.09 / len(cups_and_mugs)), share
