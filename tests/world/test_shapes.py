"""Procedural chairs, SDF primitives and shapes from mesh files (the ShapeNet folder reader: tests/data)."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import Delaunay, cKDTree

from objmap.data.frame import DataError
from objmap.data.shapenet import ShapeNetReader
from objmap.geometry.checks import ShapeError
from objmap.world.analytic import box_sdf
from objmap.world.shapes import (
    FAMILIES,
    PART_NAMES,
    Z_UP_FRONT_MINUS_Y,
    MeshShape,
    build_chair_primitives,
    chair_split,
    load_mesh,
    load_mesh_shape,
    make_chair,
    sample_chair_params,
)
from objmap.world.shapes.mesh_shape import SurfaceDistance, closest_point_on_triangles
from objmap.world.shapes.primitives import (
    ArcTube,
    CappedCylinder,
    Capsule,
    PrimitiveUnion,
    RoundCone,
    RoundedBox,
    capsule_sdf,
    rotation_x,
    rotation_y,
    round_cone_sdf,
)

PART = {name: i for i, name in enumerate(PART_NAMES)}
WITH_BACK = ("dining", "armchair", "office", "sled", "slatback")
MESH_SEEDS = list(range(12))  # two chairs of every family (the family is seed % 6)


@functools.lru_cache(maxsize=None)
def chair(seed: int):
    return make_chair(seed)  # one object per seed, so each mesh is built once (it is cached on the object)


def family_seed(family: str) -> int:
    return FAMILIES.index(family)


# ---------------------------------------------------------------------------------------------------------------
# Primitives

PRIMITIVES = {
    "box": RoundedBox((0.1, -0.05, 0.02), (0.3, 0.1, 0.2), 0.0),
    "rounded_box": RoundedBox((0.0, 0.1, 0.0), (0.25, 0.08, 0.3), 0.03, 0.12, rotation_x(20) @ rotation_y(35)),
    "disc": RoundedBox((0.0, 0.0, 0.0), (0.3, 0.04, 0.3), 0.01, 0.3),
    "capsule": Capsule((-0.2, -0.1, 0.0), (0.25, 0.2, 0.1), 0.06),
    "round_cone": RoundCone((-0.2, -0.25, 0.05), (0.1, 0.3, -0.1), 0.09, 0.03),
    "cylinder": CappedCylinder((0.0, -0.2, 0.1), (0.1, 0.25, -0.1), 0.12, 0.02),
    "arc": ArcTube.in_plane((0.0, 0.0, 0.0), (0, 0, 1.0), (0, 1.0, 0), 0.25, 0.04, -0.5, 2.0),
    "torus": ArcTube.in_plane((0.0, 0.1, 0.0), (1.0, 0, 0), (0, 0, 1.0), 0.3, 0.05, 0.0, 2 * math.pi),
}


class TestPrimitives:
    def test_box_without_rounding_matches_analytic_box(self):
        q = torch.randn(2000, 3, dtype=torch.float64) * 0.5
        b = PRIMITIVES["box"]
        ref = box_sdf(q, torch.tensor(b.center), torch.tensor(b.half))
        assert torch.allclose(b.sdf(q), ref, atol=1e-12)

    def test_round_cone_with_equal_radii_is_a_capsule(self):
        q = torch.randn(2000, 3, dtype=torch.float64)
        a, b = torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64), torch.tensor([-0.3, 0.4, 0.0], dtype=torch.float64)
        ref = capsule_sdf(q, a, b, 0.07)
        assert torch.allclose(round_cone_sdf(q, a, b, 0.07, 0.07 + 1e-12), ref, atol=1e-9)

    def test_disc_box_is_a_rounded_cylinder(self):
        q = torch.randn(2000, 3, dtype=torch.float64) * 0.4
        disc = PRIMITIVES["disc"]
        cyl = CappedCylinder((0, -0.04, 0), (0, 0.04, 0), 0.3, 0.01)
        assert torch.allclose(disc.sdf(q), cyl.sdf(q), atol=1e-9)

    @pytest.mark.parametrize("name", sorted(PRIMITIVES))
    def test_sdf_is_exact(self, name):
        """Exactness: from p, the step -sdf(p) grad lands on the surface, and no surface is nearer (the ball of
        radius |sdf(p)| holds no sign change)."""
        prim = PRIMITIVES[name]
        g = torch.Generator().manual_seed(1)
        p = (torch.rand(3000, 3, generator=g, dtype=torch.float64) - 0.5) * 1.2
        p.requires_grad_(True)
        d = prim.sdf(p)
        (grad,) = torch.autograd.grad(d.sum(), p)
        p, d = p.detach(), d.detach()
        ok = grad.norm(dim=-1) > 0.5
        assert ok.float().mean() > 0.99
        assert torch.allclose(grad[ok].norm(dim=-1), torch.ones(int(ok.sum()), dtype=p.dtype), atol=1e-6)
        foot = p[ok] - d[ok, None] * grad[ok]
        assert prim.sdf(foot).abs().max() < 1e-6
        u = torch.randn(len(p), 3, generator=g, dtype=p.dtype)
        u = u / u.norm(dim=-1, keepdim=True) * torch.rand(len(p), 1, generator=g, dtype=p.dtype) ** (1 / 3)
        inner = p + 0.98 * d.abs()[:, None] * u
        assert torch.equal(prim.sdf(inner) < 0, d < 0)

    @pytest.mark.parametrize("name", sorted(PRIMITIVES))
    def test_bounds_are_tight(self, name):
        prim = PRIMITIVES[name]
        lo, hi = prim.bounds()
        g = torch.stack(torch.meshgrid(*[torch.linspace(-0.7, 0.7, 71, dtype=torch.float64)] * 3, indexing="ij"), -1)
        inside = g.reshape(-1, 3)[prim.sdf(g.reshape(-1, 3)) < 0].numpy()
        assert (inside >= lo - 1e-9).all() and (inside <= hi + 1e-9).all()
        np.testing.assert_allclose(inside.min(0), lo, atol=0.021)  # grid spacing 0.02
        np.testing.assert_allclose(inside.max(0), hi, atol=0.021)

    def test_union_is_min_with_part_of_nearest(self):
        prims = [
            RoundedBox((0.1, -0.05, 0.02), (0.3, 0.1, 0.2), part=3),
            Capsule((-0.2, -0.1, 0), (0.25, 0.2, 0.1), 0.06, 5),
        ]
        u = PrimitiveUnion(prims)
        q = torch.randn(500, 3, dtype=torch.float64)
        d, part = u.sdf_and_part(q)
        d0, d1 = prims[0].sdf(q), prims[1].sdf(q)
        assert torch.equal(d, torch.minimum(d0, d1)) and torch.equal(u.sdf(q), d)
        assert torch.equal(part, torch.where(d0 <= d1, 3, 5))

    def test_bad_points_shape(self):
        with pytest.raises(ShapeError):
            PrimitiveUnion([PRIMITIVES["box"]]).sdf(torch.zeros(4, 2))


# ---------------------------------------------------------------------------------------------------------------
# Procedural chairs


class TestChairMesh:
    @pytest.mark.parametrize("seed", MESH_SEEDS)
    def test_watertight_and_connected(self, seed):
        m = chair(seed).mesh
        assert m.is_watertight and m.is_winding_consistent and m.volume > 0
        assert len(m.split(only_watertight=False)) == 1  # no floating parts

    @pytest.mark.parametrize("seed", MESH_SEEDS)
    def test_canonical_bounding_box(self, seed):
        c = chair(seed)
        lo, hi = c.bounds  # exact, from the primitives
        np.testing.assert_allclose(lo + hi, 0, atol=1e-12)
        assert abs(np.linalg.norm(hi - lo) - 1) < 1e-12
        mlo, mhi = c.mesh.bounds
        np.testing.assert_allclose(mlo, lo, atol=1e-3)
        np.testing.assert_allclose(mhi, hi, atol=1e-3)

    @pytest.mark.parametrize("seed", MESH_SEEDS)
    def test_face_parts(self, seed):
        c = chair(seed)
        fp = c.face_part
        assert fp.shape == (len(c.mesh.faces),) and fp.dtype == np.int64
        present = {PART_NAMES[i] for i in np.unique(fp)}
        assert "seat" in present
        assert ("back" in present) == (c.family in WITH_BACK)
        assert ("arms" in present) == (c.params.arm_style != "none")
        assert present & {"legs", "base"}

    @pytest.mark.parametrize("seed", MESH_SEEDS)
    def test_stands_on_its_legs(self, seed):
        """y is up: what touches the floor (the bottom of the bbox) is legs or base, and the chair is stable
        (the centre of mass lies over the convex hull of the floor contacts)."""
        c = chair(seed)
        m, fp = c.mesh, c.face_part
        floor = m.bounds[0][1]
        low = m.triangles_center[:, 1] < floor + 2e-3
        assert low.any() and set(fp[low]) <= {PART["legs"], PART["base"]}
        contacts = m.vertices[m.vertices[:, 1] < floor + 2e-3][:, [0, 2]]
        assert Delaunay(contacts).find_simplex(m.center_mass[[0, 2]][None])[0] >= 0

    @pytest.mark.parametrize("family", WITH_BACK)
    def test_back_is_above_the_seat_at_minus_z(self, family):
        c = chair(family_seed(family))
        m, fp = c.mesh, c.face_part
        back, seat = m.triangles_center[fp == PART["back"]], m.triangles_center[fp == PART["seat"]]
        assert back[:, 1].max() > seat[:, 1].max() + 0.1
        assert back[:, 1].max() > m.bounds[1][1] - 0.01  # the back is the top of the chair
        top = back[back[:, 1] > seat[:, 1].max()]
        assert top[:, 2].mean() < seat[:, 2].mean() - 0.1  # the front faces +z

    @pytest.mark.parametrize("seed", MESH_SEEDS)
    def test_sdf_sign_matches_mesh(self, seed):
        c = chair(seed)
        lo, hi = c.bounds
        g = torch.Generator().manual_seed(seed)
        p = torch.rand(4000, 3, generator=g, dtype=torch.float64) * torch.tensor(hi - lo) + torch.tensor(lo)
        inside = c.mesh.contains(p.numpy())
        assert ((c.sdf(p) < 0).numpy() == inside).mean() >= 0.99
        assert torch.equal(c.occupancy(p), c.sdf(p) < 0)

    @pytest.mark.parametrize("seed", MESH_SEEDS)
    def test_sdf_vanishes_on_mesh(self, seed):
        c = chair(seed)
        d = c.sdf(torch.as_tensor(np.array(c.mesh.vertices)))
        assert d.abs().max() < 2e-3

    @pytest.mark.parametrize("seed", MESH_SEEDS[:6])
    def test_sdf_is_a_distance(self, seed):
        """|sdf| is at most the distance to the surface everywhere, and equals it outside (union of exact SDFs)."""
        c = chair(seed)
        m = c.mesh
        dense, _ = trimesh.sample.sample_surface(m, 200_000, seed=0)
        tree = cKDTree(np.concatenate([dense, m.vertices]))
        rng = np.random.default_rng(seed)
        lo, hi = c.bounds
        p = np.concatenate([rng.uniform(lo - 0.1, hi + 0.1, (3000, 3)), dense[:2000] + rng.normal(0, 0.02, (2000, 3))])
        ref = tree.query(p)[0]  # >= distance to the mesh, by at most the sample spacing
        d = c.sdf(torch.as_tensor(p)).numpy()
        assert (np.abs(d) <= ref + 2e-3).all()
        out = d > 0
        assert np.abs(d[out] - ref[out]).max() < 4e-3

    def test_surface_samples(self):
        c = chair(3)
        p, n = c.sample_surface(5000, seed=1, dtype=torch.float64)
        assert p.shape == n.shape == (5000, 3)
        assert c.sdf(p).abs().max() < 1e-5
        assert torch.allclose(n.norm(dim=-1), torch.ones(5000, dtype=torch.float64), atol=1e-6)
        assert (c.sdf(p + 2e-3 * n) > 0).float().mean() > 0.99  # normals point outwards
        p2, _ = c.sample_surface(5000, seed=1, dtype=torch.float64)
        assert torch.equal(p, p2)


class TestChairParameters:
    def test_every_seed_stands_on_the_floor(self):
        """For all 1,200 seeds: the lowest primitives end exactly on the floor, and are legs or base."""
        for seed in range(1200):
            prims = build_chair_primitives(sample_chair_params(seed))
            lows = np.array([p.bounds()[0][1] for p in prims])
            parts = {prims[i].part for i in np.flatnonzero(lows < 1e-9)}
            assert abs(lows.min()) < 1e-9, seed
            assert parts <= {PART["legs"], PART["base"]}, seed

    @pytest.mark.parametrize("family", FAMILIES)
    def test_sdf_is_the_scaled_metric_sdf(self, family):
        c = chair(family_seed(family))
        p = torch.rand(500, 3, dtype=torch.float64) - 0.5
        metric = c.union.sdf(p / c.scale + torch.as_tensor(c.center))
        assert torch.allclose(c.sdf(p), metric * c.scale, atol=1e-12)
        assert 0.6 < 1 / c.scale < 1.5  # metric diagonal of a chair or stool, metres

    @pytest.mark.parametrize("family", FAMILIES)
    def test_float32_matches_float64(self, family):
        c = chair(family_seed(family))
        p = torch.rand(2000, 3, dtype=torch.float64) - 0.5
        d32 = c.sdf(p.float())
        assert d32.dtype == torch.float32
        assert torch.allclose(d32.double(), c.sdf(p), atol=1e-5)

    def test_unknown_family(self):
        with pytest.raises(ValueError, match="family"):
            sample_chair_params(0, family="sofa")


class TestChairDeterminism:
    def test_same_seed_same_chair(self):
        a, b = make_chair(9, voxel=1 / 128), make_chair(9, voxel=1 / 128)
        assert a.params == b.params
        assert np.array_equal(a.mesh.vertices, b.mesh.vertices) and np.array_equal(a.mesh.faces, b.mesh.faces)
        assert np.array_equal(a.face_part, b.face_part)

    def test_different_seeds_differ(self):
        params = [sample_chair_params(s) for s in range(60)]
        assert len(set(params)) == 60
        assert not np.array_equal(chair(0).bounds[1], chair(6).bounds[1])  # two dining chairs

    def test_family_override_keeps_the_seed(self):
        p = sample_chair_params(5, family="stool")
        assert p.family == "stool" and p == sample_chair_params(5, family="stool")
        assert sample_chair_params(5).family == FAMILIES[5 % len(FAMILIES)]

    def test_splits(self):
        train, val, test = chair_split("train"), chair_split("val"), chair_split("test")
        assert (len(train), len(val), len(test)) == (1000, 100, 100)
        assert not (set(train) & set(val) or set(train) & set(test) or set(val) & set(test))
        families = {sample_chair_params(s).family for s in train}
        assert families == set(FAMILIES)
        with pytest.raises(ValueError, match="train"):
            chair_split("training")


# ---------------------------------------------------------------------------------------------------------------
# Shapes from mesh files


def open_box(extents=(0.6, 0.4, 0.3), offset=(1.0, 2.0, -0.5), scale=3.0) -> trimesh.Trimesh:
    """A box with one face (two triangles) removed, moved and scaled away from the canonical frame."""
    box = trimesh.creation.box(extents=extents)
    m = trimesh.Trimesh(box.vertices * scale + np.asarray(offset), box.faces[2:], process=False)
    assert not m.is_watertight
    return m


def canonical_box_half(extents=(0.6, 0.4, 0.3)) -> np.ndarray:
    e = np.asarray(extents)
    return e / np.linalg.norm(e) / 2


class TestSurfaceDistance:
    def test_closest_point_matches_trimesh(self):
        rng = np.random.default_rng(0)
        tri, p = rng.normal(size=(3000, 3, 3)), rng.normal(size=(3000, 3)) * 2
        ref = trimesh.triangles.closest_point(tri, p)
        np.testing.assert_allclose(closest_point_on_triangles(p, tri[:, 0], tri[:, 1], tri[:, 2]), ref, atol=1e-10)

    def test_distance_to_a_box(self):
        box = trimesh.creation.box(extents=(0.6, 0.4, 0.3))
        p = np.random.default_rng(1).uniform(-0.6, 0.6, (3000, 3))
        half = torch.tensor([0.3, 0.2, 0.15], dtype=torch.float64)
        ref = box_sdf(torch.as_tensor(p), torch.zeros(3, dtype=torch.float64), half).abs()
        np.testing.assert_allclose(SurfaceDistance(box, n_samples=2000)(p), ref.numpy(), atol=1e-9)


class TestMeshShape:
    @pytest.mark.parametrize("ext", ["obj", "off", "ply"])
    def test_open_box_is_repaired(self, tmp_path, ext):
        path = tmp_path / f"open_box.{ext}"
        open_box().export(path)
        shape = load_mesh_shape(path, repair_resolution=64)
        assert shape.repaired and shape.mesh.is_watertight
        lo, hi = shape.raw.bounds  # normalised: centred, unit diagonal
        np.testing.assert_allclose(lo + hi, 0, atol=1e-9)
        assert abs(np.linalg.norm(hi - lo) - 1) < 1e-9
        half = canonical_box_half()
        p = torch.as_tensor(np.random.default_rng(0).uniform(-1.2 * half, 1.2 * half, (5000, 3)))
        ref = (p.abs() < torch.as_tensor(half)).all(-1)
        assert (shape.occupancy(p) == ref).float().mean() > 0.98
        assert torch.equal(shape.sdf(p) < 0, shape.occupancy(p))
        exact = box_sdf(p, torch.zeros(3, dtype=torch.float64), torch.as_tensor(half))
        assert (shape.sdf(p) - exact).abs().quantile(0.99) < 0.01  # within a voxel (1/64 of the box)

    def test_closed_mesh_is_used_as_is(self):
        box = trimesh.creation.box(extents=(0.6, 0.4, 0.3))
        shape = MeshShape(box)
        assert not shape.repaired and len(shape.mesh.faces) == 12
        half = canonical_box_half()
        p = torch.as_tensor(np.random.default_rng(1).uniform(-0.5, 0.5, (3000, 3)))
        exact = box_sdf(p, torch.zeros(3, dtype=torch.float64), torch.as_tensor(half))
        assert torch.allclose(shape.sdf(p), exact, atol=1e-9)

    def test_inverted_closed_mesh_is_turned_outwards(self):
        box = trimesh.creation.box(extents=(0.6, 0.4, 0.3))
        box.invert()
        shape = MeshShape(box)
        assert not shape.repaired
        assert shape.mesh.volume > 0 and bool(shape.occupancy(torch.zeros(1, 3, dtype=torch.float64))[0])

    def test_open_sheet_becomes_a_thin_slab(self):
        quad = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1.0]], [[0, 1, 2], [0, 2, 3]])
        shape = MeshShape(quad, repair_resolution=64)
        assert shape.repaired and shape.mesh.is_watertight
        h = 1 / math.sqrt(2) / 63
        p = torch.tensor([[0.1, 0.0, -0.2], [0.1, 0.5 * h, 0.2], [0.1, 2.5 * h, 0.0]], dtype=torch.float64)
        assert shape.occupancy(p).tolist() == [True, True, False]

    def test_rotation(self):
        tall_z = trimesh.creation.box(extents=(0.3, 0.4, 1.0))
        shape = MeshShape(tall_z, rotation=Z_UP_FRONT_MINUS_Y)
        ext = shape.mesh.extents
        assert ext[1] == pytest.approx(ext.max())  # z up became y up
        with pytest.raises(ValueError, match="rotation"):
            MeshShape(tall_z, rotation=np.diag([1.0, 1.0, -1.0]))

    def test_surface_samples(self):
        shape = MeshShape(trimesh.creation.box(extents=(0.6, 0.4, 0.3)))
        p, n = shape.sample_surface(500, seed=0)
        assert p.shape == n.shape == (500, 3) and p.dtype == torch.float32
        assert shape.sdf(p.double()).abs().max() < 1e-6

    def test_no_faces(self, tmp_path):
        path = tmp_path / "points.obj"
        path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
        with pytest.raises(DataError, match="points.obj.*face"):
            load_mesh(path)
        with pytest.raises(DataError, match="face"):
            MeshShape(trimesh.Trimesh(np.zeros((3, 3)), np.zeros((0, 3), dtype=int)))

    def test_missing_file(self, tmp_path):
        with pytest.raises(DataError, match="nothing.off.*not found"):
            load_mesh_shape(tmp_path / "nothing.off")

    def test_unreadable_file(self, tmp_path):
        path = tmp_path / "broken.ply"
        path.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\nend_header\n\x00\x01")
        with pytest.raises(DataError, match="broken.ply"):
            load_mesh(path)


class TestRealMeshes:
    SHAPENET_ID = "21bfb150cfc23accb01c58badc8bbc39"

    @staticmethod
    def check_chair_frame(shape: MeshShape):
        m = shape.mesh
        assert m.is_watertight
        ext = m.extents
        assert ext[1] == ext.max()  # y up: the chair is taller than wide or deep
        pts, _ = trimesh.sample.sample_surface(m, 20_000, seed=0)
        upper = pts[pts[:, 1] > 0.2]  # well above the seat: the back
        assert upper[:, 2].mean() < -0.1  # the back is at -z, the front faces +z
        assert abs(upper[:, 0].mean()) < 0.05  # and centred left-right

    def test_shapenet_v1_chair(self, shared_data):
        reader = ShapeNetReader(shared_data / "meshes" / "shapenet_v1_layout", "03001627", repair_resolution=64)
        assert reader.ids == [self.SHAPENET_ID] and reader.models[0].layout == "v1"
        shape = reader[0]
        assert shape.repaired  # the real CAD model is not watertight
        np.testing.assert_allclose(np.linalg.norm(np.subtract(*shape.raw.bounds)), 1.0, atol=1e-9)
        self.check_chair_frame(shape)

    def test_modelnet_off_chair(self, shared_data):
        shape = load_mesh_shape(shared_data / "meshes" / "chair_modelnet_like.off", Z_UP_FRONT_MINUS_Y, 64)
        self.check_chair_frame(shape)
        lo, hi = shape.raw.bounds
        np.testing.assert_allclose(lo + hi, 0, atol=1e-9)
