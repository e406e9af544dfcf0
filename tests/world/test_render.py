import math

import numpy as np
import pytest
import torch
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector as NumpyRayCaster

from objmap.geometry.camera import backproject_depth, look_at
from objmap.geometry.checks import ShapeError
from objmap.geometry.lie import invert_transform, so3_exp, transform_points
from objmap.geometry.mesh_raycast import MeshRayCaster, ray_plane_hit
from objmap.world.human import HUMAN_PARTS, HumanWalker, human_mesh
from objmap.world.render import (
    DepthNoise,
    PointLight,
    SceneObject,
    object_albedo,
    random_lights,
    render,
    value_noise,
)
from objmap.world.room import CEILING, FLOOR, WALL, Room

W, H = 80, 60


def intrinsics(width=W, height=H, f=70.0):
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]], dtype=np.float64)


def pose(omega=(0.0, 0.0, 0.0), t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = so3_exp(torch.tensor(omega, dtype=torch.float64)).numpy()
    T[:3, 3] = t
    return T


def camera(eye, target) -> np.ndarray:
    d = torch.float64
    return look_at(
        torch.tensor(eye, dtype=d), torch.tensor(target, dtype=d), torch.tensor([0.0, 1.0, 0.0], dtype=d)
    ).numpy()


def pixel_rays(K, width, height, T_world_cam):
    """World ray origins and directions (unit camera z) of every pixel, row-major."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    d = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], -1) @ np.linalg.inv(K).T
    return np.broadcast_to(T_world_cam[:3, 3], d.shape), d @ T_world_cam[:3, :3].T


def erode(mask: np.ndarray) -> np.ndarray:
    m = np.pad(mask, 1)
    return mask & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]


LIGHT = [PointLight([0.0, 0.0, 0.0], [1.0, 1.0, 1.0])]


class TestDepth:
    def test_sphere_matches_analytic_ray_sphere(self):
        r, c = 0.3, np.array([0.08, -0.05, 1.6])
        obj = SceneObject(trimesh.creation.icosphere(4), pose((0.3, -0.2, 0.5), c), scale=r, instance_id=1)
        K = intrinsics()
        out = render(None, [obj], LIGHT, K, np.eye(4), W, H)
        _, d = pixel_rays(K, W, H, np.eye(4))
        b = d @ c
        disc = b**2 - (d * d).sum(-1) * (c @ c - r**2)
        hit = disc > 0
        t = np.where(hit, (b - np.sqrt(np.maximum(disc, 0))) / (d * d).sum(-1), 0.0).reshape(H, W)
        # Away from the silhouette (incidence below 60 degrees) the error is the faceting of the icosphere.
        p = t[..., None] * d.reshape(H, W, 3)
        n = (p - c) / r
        cos = np.abs((n * d.reshape(H, W, 3)).sum(-1)) / np.linalg.norm(d.reshape(H, W, 3), axis=-1)
        inner = hit.reshape(H, W) & (cos > 0.5)
        assert inner.sum() > 300
        assert (out.depth[inner] > 0).all()
        err = np.abs(out.depth[inner] - t[inner])
        assert err.max() < 2e-3
        # The icosphere is inscribed: it is never in front of the true sphere.
        assert (out.depth[inner] >= t[inner] - 1e-9).all()
        assert out.depth.dtype == np.float32 and (out.depth[~hit.reshape(H, W)] == 0).all()

    def test_box_is_exact(self):
        ext = np.array([0.5, 0.3, 0.4])
        s = 0.8
        T_wo = pose((0.4, 0.7, -0.2), (0.1, 0.05, 0.2))
        obj = SceneObject(trimesh.creation.box(ext), T_wo, scale=s, instance_id=3)
        T_wc = camera([0.6, -0.5, -1.2], [0.1, 0.05, 0.2])
        K = intrinsics()
        out = render(None, [obj], LIGHT, K, T_wc, W, H)
        # Analytic slab test in the canonical frame (the Sim(3) keeps the ray parameter).
        o, d = pixel_rays(K, W, H, T_wc)
        oc, dc = obj.to_canonical(o), d @ T_wo[:3, :3] / s
        with np.errstate(divide="ignore"):
            t1, t2 = (-ext / 2 - oc) / dc, (ext / 2 - oc) / dc
        tn, tf = np.minimum(t1, t2).max(-1), np.maximum(t1, t2).min(-1)
        hit = (tn <= tf) & (tf > 0)
        ref = np.where(hit, tn, 0.0).reshape(H, W)
        interior = erode(hit.reshape(H, W))
        assert interior.sum() > 200
        np.testing.assert_allclose(out.depth[interior], ref[interior], atol=1e-5, rtol=0)
        assert (out.instance[interior] == 3).all()

    def test_backprojection_lands_on_canonical_mesh(self):
        mesh = trimesh.creation.torus(1.0, 0.35, major_sections=48, minor_sections=24)
        s = 0.4
        T_wo = pose((0.9, 0.1, 0.3), (0.2, 1.0, 0.5))
        obj = SceneObject(mesh, T_wo, scale=s, instance_id=2, cls="ring")
        T_wc = camera([1.0, 1.8, -1.0], [0.2, 1.0, 0.5])
        K = intrinsics()
        out = render(Room(), [obj], random_lights(0), K, T_wc, W, H)
        pts_cam, valid = backproject_depth(torch.from_numpy(out.depth).double(), torch.from_numpy(K))
        pts_w = transform_points(torch.from_numpy(T_wc), pts_cam.reshape(-1, 3))
        sim3 = torch.from_numpy(T_wo @ np.diag([s, s, s, 1.0]))
        pts_c = transform_points(invert_transform(sim3), pts_w).numpy()
        sel = (out.instance.ravel() == 2) & valid.numpy().ravel()
        assert sel.sum() > 150
        _, dist, _ = trimesh.proximity.closest_point(mesh, pts_c[sel][::2])
        assert dist.max() < 1e-4


class TestInstanceMask:
    def test_mask_matches_independent_ray_caster(self):
        mesh = trimesh.creation.torus(1.0, 0.4, major_sections=32, minor_sections=16)
        obj = SceneObject(mesh, pose((1.1, 0.2, 0.0), (0.05, 0.0, 2.0)), scale=0.5, instance_id=5, cls="ring")
        K = intrinsics()
        out = render(None, [obj], LIGHT, K, np.eye(4), W, H)
        placed = trimesh.Trimesh(obj.world_vertices(), mesh.faces, process=False)
        o, d = pixel_rays(K, W, H, np.eye(4))
        loc, ray, _ = NumpyRayCaster(placed).intersects_location(o, d, multiple_hits=False)
        ref = np.zeros(W * H, bool)
        ref[ray] = True
        ref = ref.reshape(H, W)
        got = out.instance == 5
        iou = (got & ref).sum() / (got | ref).sum()
        assert ref.sum() > 300 and iou >= 0.99
        assert set(np.unique(out.instance)) == {0, 5} and out.classes == {5: "ring"}
        # The same hits at the same depth (nearest of the independent caster's hits).
        ref_depth = np.full(W * H, np.inf)
        np.minimum.at(ref_depth, ray, loc[:, 2])
        both = (got & ref).ravel()
        np.testing.assert_allclose(out.depth.ravel()[both], ref_depth[both], atol=1e-5)

    def test_nearest_object_wins_and_classes_list_visible_ids(self):
        sphere = trimesh.creation.icosphere(3)
        front = SceneObject(sphere, pose(t=(0.0, 0.0, 1.5)), scale=0.2, instance_id=7, cls="ball")
        back = SceneObject(sphere, pose(t=(0.1, 0.0, 3.0)), scale=0.6, instance_id=2, cls="chair")
        hidden = SceneObject(sphere, pose(t=(0.0, 0.0, -2.0)), scale=0.3, instance_id=9, cls="behind")
        out = render(None, [back, front, hidden], LIGHT, intrinsics(), np.eye(4), W, H)
        assert out.instance[H // 2, W // 2] == 7
        assert set(np.unique(out.instance)) == {0, 2, 7}
        assert out.classes == {2: "chair", 7: "ball"}
        assert out.instance.dtype == np.int32
        # The back sphere is visible around the front one and lies further away.
        assert out.depth[out.instance == 2].min() > out.depth[out.instance == 7].max()


class TestBackend:
    def test_depth_equals_a_cast_of_the_inverse_intrinsics_grid(self):
        """The renderer's pixel rays (``geometry.camera.pixel_rays``) give, bit for bit, the float32 depth of
        the ``K^-1 [u, v, 1]`` grid cast through the same ``MeshRayCaster``."""
        K = intrinsics(48, 36, 40.0)
        T_wc = camera([0.3, 0.2, -0.6], [0.0, 0.0, 1.5])
        objs = [
            SceneObject(trimesh.creation.icosphere(2), pose(t=(0.0, 0.0, 1.5)), 0.4, 1),
            SceneObject(trimesh.creation.box(extents=(0.5, 0.3, 0.4)), pose((0.3, 0.5, 0.1), (0.4, 0.2, 2.2)), 1.0, 2),
        ]
        out = render(None, objs, [], K, T_wc, 48, 36)
        o, d = pixel_rays(K, 48, 36, T_wc)
        V = np.concatenate([ob.world_vertices() for ob in objs])
        F = np.concatenate([objs[0].mesh.faces, objs[1].mesh.faces + len(objs[0].mesh.vertices)])
        caster = MeshRayCaster(V, F, T_wc[:3, 3])
        tri = caster.first(T_wc[None, :3, 3], d)
        hit = np.nonzero(tri >= 0)[0]
        t, _ = ray_plane_hit(V[F[tri[hit]]], o[hit], d[hit])
        ref = np.zeros(48 * 36)
        ref[hit] = np.where(t > 0, t, 0.0)
        assert (ref > 0).sum() > 200
        np.testing.assert_array_equal(out.depth.ravel(), ref.astype(np.float32))

    def test_numpy_fallback_matches_embree(self, monkeypatch):
        room = Room()
        ball = SceneObject(trimesh.creation.icosphere(2), pose(t=(0.0, 0.6, 1.5)), 0.3, 1)
        light = [PointLight([0.3, 2.5, 1.5], [4.0, 4.0, 4.0])]
        args = (room, [ball], light, intrinsics(40, 30, 35.0), camera([0.0, 1.2, -0.8], [0.0, 0.0, 1.5]), 40, 30)
        fast = render(*args, shadows=True)
        monkeypatch.setattr(trimesh.ray, "has_embree", False)
        with pytest.warns(UserWarning, match="embreex not available"):
            slow = render(*args, shadows=True)
        assert (fast.instance != slow.instance).sum() <= 2
        same = fast.instance == slow.instance
        np.testing.assert_allclose(fast.depth[same], slow.depth[same], atol=1e-5)
        assert (np.abs(fast.rgb.astype(int) - slow.rgb.astype(int)).max(-1) > 1).mean() < 0.02


class TestRoom:
    def test_floor_pixels_have_the_analytic_plane_depth(self):
        room = Room(size=(5.0, 7.0), height=2.6)
        T_wc = camera([0.3, 1.4, -1.0], [0.0, 0.0, 1.5])
        K = intrinsics()
        out = render(room, [], random_lights(1, bounds=room), K, T_wc, W, H)
        o, d = pixel_rays(K, W, H, T_wc)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -o[:, 1] / d[:, 1]
        p = o + t[:, None] * d
        (x0, _, z0), (x1, _, z1) = room.bounds
        floor = (
            (d[:, 1] < 0)
            & (p[:, 0] > x0 + 0.01)
            & (p[:, 0] < x1 - 0.01)
            & (p[:, 2] > z0 + 0.01)
            & (p[:, 2] < z1 - 0.01)
        )
        floor = floor.reshape(H, W)
        assert floor.sum() > 0.3 * W * H
        np.testing.assert_allclose(out.depth[floor], t.reshape(H, W)[floor], rtol=1e-6)
        assert (out.instance == 0).all() and out.classes == {}
        # Inside a closed room every pixel has a return.
        assert (out.depth > 0).all()

    def test_mesh_faces_point_inwards_with_materials(self):
        room = Room(ceiling=True)
        m = room.mesh
        centre = np.array([0.0, room.height / 2, 0.0])
        assert (((centre - m.triangles_center) * m.face_normals).sum(-1) > 0).all()
        mat = room.face_material
        assert (mat == FLOOR).sum() == 2 and (mat == WALL).sum() == 8 and (mat == CEILING).sum() == 2
        np.testing.assert_allclose(m.face_normals[mat == FLOOR], [[0, 1, 0]] * 2, atol=1e-12)
        assert len(Room(ceiling=False).mesh.faces) == 10

    def test_floor_texture_is_a_checker_by_world_coordinates(self):
        room = Room(checker_size=0.5)
        a = room.albedo(np.array([[0.25, 0.0, 0.25], [0.75, 0.0, 0.25], [1.25, 0.0, 0.25]]), np.full(3, FLOOR))
        # Neighbouring squares alternate between the two colours' hues.
        ratio = lambda c: c / c.sum()  # noqa: E731
        np.testing.assert_allclose(ratio(a[0]), ratio(np.array(room.floor_colors[0])), atol=1e-9)
        np.testing.assert_allclose(ratio(a[1]), ratio(np.array(room.floor_colors[1])), atol=1e-9)
        assert a[0].sum() > a[1].sum()
        assert np.array_equal(room.albedo(np.zeros((1, 3)), [WALL]), room.albedo(np.zeros((1, 3)), [WALL]))


class TestTexture:
    def test_value_noise_is_seeded_smooth_and_in_range(self):
        p = np.random.default_rng(0).uniform(-5, 5, (2000, 3))
        a, b, c = value_noise(p, 1, 3.0), value_noise(p, 1, 3.0), value_noise(p, 2, 3.0)
        assert np.array_equal(a, b) and not np.allclose(a, c)
        assert a.min() >= 0 and a.max() <= 1 and a.std() > 0.05
        # Lipschitz: a 1 mm step changes the field by far less than its range.
        step = np.abs(value_noise(p + 1e-3, 1, 3.0) - a)
        assert step.max() < 0.05

    def test_object_albedo_keeps_the_part_colour_hue_range(self):
        p = np.random.default_rng(0).uniform(-1, 1, (500, 3))
        colors = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        alb = object_albedo(p, np.r_[np.zeros(250, int), np.ones(250, int)], colors, 3, 6.0)
        assert (alb[:250, 1:] == 0).all() and (alb[250:, :2] == 0).all()
        assert 0.45 <= alb[:250, 0].min() and alb[:250, 0].max() <= 1.0 and alb[:250, 0].std() > 0.05


class TestLighting:
    def scene(self, lights, ambient=0.1, shadows=False, room=None):
        obj = SceneObject(trimesh.creation.icosphere(4), pose(t=(0.0, 0.0, 2.0)), scale=0.4, instance_id=1)
        K = intrinsics()
        return obj, K, render(room, [obj], lights, K, np.eye(4), W, H, ambient=ambient, shadows=shadows)

    def test_facing_the_light_is_brighter_and_follows_lambert(self):
        light = PointLight([2.0, 0.0, 2.0], [3.0, 2.5, 2.0])
        obj, K, out = self.scene([light], ambient=0.1)
        mask = out.instance == 1
        pts, _ = backproject_depth(torch.from_numpy(out.depth).double(), torch.from_numpy(K))
        pts = pts.numpy()[mask]
        n = out.normals[mask].astype(np.float64)
        albedo = object_albedo(
            obj.to_canonical(pts),
            obj.face_part[np.zeros(len(pts), int)],
            obj.part_colors,
            obj.texture_seed,
            obj.texture_frequency,
        )
        to_l = light.position - pts
        dist = np.linalg.norm(to_l, axis=-1)
        cos = np.maximum(0, (n * to_l).sum(-1) / dist)
        expect = albedo * (0.1 + cos[:, None] * light.intensity / dist[:, None] ** 2)
        expect8 = np.round(np.clip(expect, 0, 1) * 255)
        # float32 normals/depth: allow one grey level.
        assert np.abs(out.rgb[mask].astype(float) - expect8).max() <= 1
        right = out.rgb[H // 2, W // 2 + 8].astype(int).sum()  # normal towards +x, the light's side
        left = out.rgb[H // 2, W // 2 - 8].astype(int).sum()  # facing away: ambient only
        assert right > 2 * left

    def test_smooth_normals_follow_the_sphere(self):
        sphere = trimesh.creation.icosphere(2)
        c = np.array([0.0, 0.0, 2.0])
        errs = []
        for smooth in (False, True):
            obj = SceneObject(sphere, pose((0.2, 0.3, 0.1), c), 0.5, 1, smooth=smooth)
            out = render(None, [obj], LIGHT, intrinsics(), np.eye(4), W, H)
            mask = erode(out.instance == 1)
            pts, _ = backproject_depth(torch.from_numpy(out.depth).double(), torch.from_numpy(intrinsics()))
            ref = pts.numpy()[mask] - c
            ref /= np.linalg.norm(ref, axis=-1, keepdims=True)
            errs.append(np.degrees(np.arccos(np.clip((out.normals[mask] * ref).sum(-1), -1, 1))).mean())
            assert (np.abs(np.linalg.norm(out.normals[mask], axis=-1) - 1) < 1e-5).all()
        assert errs[1] < 0.5 * errs[0]

    def test_colour_saturates_to_uint8(self):
        _, _, out = self.scene([PointLight([0.0, 0.0, 0.0], [1e4, 1e4, 1e4])])
        mask = out.instance == 1
        assert out.rgb.dtype == np.uint8
        assert (out.rgb[mask] == 255).all()
        _, _, dark = self.scene([], ambient=0.0)
        assert (dark.rgb == 0).all()

    def test_random_lights_are_seeded_and_inside_the_room(self):
        room = Room(size=(4.0, 5.0), height=2.5)
        a, b, c = random_lights(3, 4, room), random_lights(np.random.default_rng(3), 4, room), random_lights(4, 4, room)
        assert len(a) == 4
        assert all(
            np.array_equal(x.position, y.position) and np.array_equal(x.intensity, y.intensity) for x, y in zip(a, b)
        )
        assert not np.allclose([x.position for x in a], [x.position for x in c])
        lo, hi = room.bounds
        for light in a:
            assert (light.position > lo).all() and (light.position < hi).all()
            assert light.position[1] >= room.height / 2
            assert (light.intensity > 0).all()

    def test_render_is_deterministic(self):
        room = Room()
        obj = SceneObject(trimesh.creation.icosphere(3), pose(t=(0, 1, 1)), 0.3, 1, texture_seed=4)
        args = (room, [obj], random_lights(2, 4, room), intrinsics(), camera([0, 1.5, -1], [0, 1, 1]), W, H)
        x, y = render(*args, shadows=True), render(*args, shadows=True)
        assert np.array_equal(x.rgb, y.rgb) and np.array_equal(x.depth, y.depth)

    def test_texture_moves_with_the_object(self):
        # A rotation about the view axis through the centre of a sphere keeps its silhouette, but the texture
        # turns with it: the colour of a canonical point is the same wherever the pose puts it.
        sphere = trimesh.creation.icosphere(4)
        light = [PointLight([0.0, 0.0, 0.0], [2.0, 2.0, 2.0])]
        K = intrinsics()
        a = SceneObject(sphere, pose(t=(0, 0, 2.0)), 0.5, 1, texture_seed=1)
        b = SceneObject(sphere, pose((0, 0, 0.6), (0, 0, 2.0)), 0.5, 1, texture_seed=1)
        ra = render(None, [a], light, K, np.eye(4), W, H)
        rb = render(None, [b], light, K, np.eye(4), W, H)
        assert not np.array_equal(ra.rgb, rb.rgb)
        # Texture has contrast (the photometric baselines need gradients).
        m = erode(ra.instance == 1)
        assert ra.rgb[m].astype(float).std(0).min() > 5

    def test_shadows_darken_the_floor_under_an_object(self):
        room = Room()
        ball = SceneObject(trimesh.creation.icosphere(3), pose(t=(0.0, 0.6, 1.5)), 0.3, 1)
        light = [PointLight([0.0, 2.5, 1.5], [4.0, 4.0, 4.0])]
        T_wc = camera([0.0, 1.2, -0.8], [0.0, 0.0, 1.5])
        K = intrinsics()
        lit = render(room, [ball], light, K, T_wc, W, H, shadows=False)
        shad = render(room, [ball], light, K, T_wc, W, H, shadows=True)
        # The floor point straight below the ball.
        p = T_wc[:3, :3].T @ (np.array([0.0, 0.0, 1.5]) - T_wc[:3, 3])
        u, v = (K @ (p / p[2]))[:2].round().astype(int)
        assert lit.instance[v, u] == 0 and lit.rgb[v, u].sum() > 2 * shad.rgb[v, u].sum()
        # Pixels no shadow ray blocks are unchanged; shading never brightens.
        assert (shad.rgb.astype(int) <= lit.rgb.astype(int)).all()
        assert np.array_equal(lit.depth, shad.depth)


def plane(depth=1.0, shape=(120, 160)):
    d = np.full(shape, depth, dtype=np.float32)
    n = np.zeros(shape + (3,), dtype=np.float32)
    n[..., 2] = -1.0
    return d, n


ONLY_AXIAL = dict(quantize=False, grazing_start_deg=90.0, edge_dropout=0.0, holes_per_frame=0.0)


class TestDepthNoise:
    def test_off_by_default(self):
        obj = SceneObject(trimesh.creation.box((1, 1, 1)), pose(t=(0, 0, 2.0)), 1.0, 1)
        out = render(None, [obj], LIGHT, intrinsics(), np.eye(4), W, H)
        assert out.depth is out.depth_exact
        assert np.allclose(out.depth[H // 2, W // 2], 1.5, atol=1e-6)

    @pytest.mark.parametrize("z", [0.8, 2.0, 3.5])
    def test_axial_std_follows_the_model(self, z):
        noise = DepthNoise(**ONLY_AXIAL)
        d, n = plane(z)
        out = noise.apply(d, n, np.random.default_rng(0)).astype(np.float64)
        sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2
        res = out - z
        assert abs(res.std() / sigma - 1) < 0.03
        assert abs(res.mean()) < 5 * sigma / math.sqrt(res.size) + 1e-6  # float32 rounding of z

    def test_quantisation_lands_on_the_disparity_lattice(self):
        noise = DepthNoise(axial=False, grazing_start_deg=90.0, edge_dropout=0.0, holes_per_frame=0.0)
        z = np.linspace(0.5, 5.0, 120 * 160).reshape(120, 160).astype(np.float32)
        out = noise.apply(z, None, 0).astype(np.float64)
        bf, q = 0.075 * 580.0, 1 / 8
        k = bf / (out * q)
        assert np.abs(k - k.round()).max() < 1e-3
        step = z.astype(np.float64) ** 2 * q / bf
        assert (np.abs(out - z) <= 0.5 * step * 1.01 + 1e-6).all()
        assert len(np.unique(out)) < len(np.unique(z)) / 4  # quantised at 5 m: steps of 7 cm

    def test_range_and_grazing_dropouts(self):
        noise = DepthNoise(axial=False, quantize=False, edge_dropout=0.0, holes_per_frame=0.0)
        d, n = plane(1.0, (40, 50))
        d[:5], d[5:10] = 0.2, 9.0
        n[20:, :25] = [1.0, 0.0, 0.0]  # seen edge-on: 90 degrees
        n[20:, 25:] = [math.sin(math.radians(60)), 0.0, -math.cos(math.radians(60))]  # below the ramp
        out = noise.apply(d, n, 0)
        assert (out[:10] == 0).all()
        assert (out[20:, :25] == 0).all()
        assert (out[10:20] == 1.0).all() and (out[20:, 25:] == 1.0).all()

    def test_edge_dropout_and_holes(self):
        d, n = plane(1.0, (60, 80))
        d[:, 40:] = 2.0
        out = DepthNoise(axial=False, quantize=False, edge_dropout=1.0, holes_per_frame=0.0).apply(d, n, 0)
        assert (out[:, 39:41] == 0).all()
        assert (out[:, :39] == 1.0).all() and (out[1:-1, 41:] == 2.0).all()
        holes = DepthNoise(**{**ONLY_AXIAL, "axial": False, "holes_per_frame": 20.0, "hole_radius_px": (3.0, 3.0)})
        out = holes.apply(*plane(1.0, (60, 80)), 1)
        frac = (out == 0).mean()
        assert 0.01 < frac < 0.3  # about 20 discs of 29 px on 4800 px
        assert set(np.unique(out)) <= {0.0, 1.0}

    def test_never_negative_nor_nan(self):
        d = np.random.default_rng(0).uniform(0.3, 0.35, (50, 50)).astype(np.float32)
        d[0, :5] = [0.0, np.nan, np.inf, -1.0, 0.31]
        out = DepthNoise(sigma_a=0.5).apply(d, None, 0)
        assert out.dtype == np.float32 and np.isfinite(out).all() and (out >= 0).all()
        assert (out == 0).mean() > 0.2  # a 0.5 m sigma pushes many below the range

    def test_seeded(self):
        room = Room()
        obj = SceneObject(trimesh.creation.icosphere(3), pose(t=(0, 1, 1)), 0.3, 1)
        args = (room, [obj], random_lights(2), intrinsics(), camera([0, 1.5, -1], [0, 1, 1]), W, H)
        a = render(*args, noise=DepthNoise(), rng=5)
        b = render(*args, noise=DepthNoise(), rng=np.random.default_rng(5))
        c = render(*args, noise=DepthNoise(), rng=6)
        assert np.array_equal(a.depth, b.depth) and not np.array_equal(a.depth, c.depth)
        assert not np.array_equal(a.depth, a.depth_exact)
        ok = (a.depth > 0) & (a.depth_exact < 3)
        assert np.abs(a.depth[ok] - a.depth_exact[ok]).max() < 0.1
        assert np.array_equal(a.instance, render(*args).instance)  # masks stay ground truth


class TestBadInput:
    def obj(self, iid=1):
        return SceneObject(trimesh.creation.icosphere(1), pose(t=(0, 0, 2)), 0.3, iid)

    def test_duplicate_instance_id(self):
        with pytest.raises(ValueError, match=r"objects\[1\]\.instance_id: 1 is already used"):
            render(None, [self.obj(1), self.obj(1)], LIGHT, intrinsics(), np.eye(4), W, H)

    def test_instance_id_zero(self):
        with pytest.raises(ValueError, match="instance_id: expected an integer >= 1"):
            self.obj(0)
        o = self.obj(1)
        o.instance_id = 0
        with pytest.raises(ValueError, match=r"objects\[0\]\.instance_id"):
            render(None, [o], LIGHT, intrinsics(), np.eye(4), W, H)

    @pytest.mark.parametrize(
        "kwargs, match",
        [
            (dict(K=np.eye(4)), "K: expected shape"),
            (dict(K=np.ones((3, 3))), "K: expected a pinhole matrix"),
            (dict(T_world_cam=np.eye(4)[:3]), "T_world_cam: expected shape"),
            (dict(T_world_cam=np.diag([2.0, 2.0, 2.0, 1.0])), "T_world_cam: expected a rigid"),
            (dict(width=0), "width: expected a positive integer"),
            (dict(height=-3), "height: expected a positive integer"),
            (dict(width=2.5), "width"),
        ],
    )
    def test_bad_camera(self, kwargs, match):
        args = dict(K=intrinsics(), T_world_cam=np.eye(4), width=W, height=H)
        args.update(kwargs)
        with pytest.raises(ValueError, match=match):
            render(None, [self.obj()], LIGHT, **args)

    def test_bad_object(self):
        with pytest.raises(ShapeError, match="T_world_object"):
            SceneObject(trimesh.creation.icosphere(1), np.eye(3), 1.0, 1)
        with pytest.raises(ValueError, match="face_part"):
            SceneObject(trimesh.creation.icosphere(1), np.eye(4), 1.0, 1, face_part=np.zeros(3))
        with pytest.raises(ValueError, match="scale"):
            SceneObject(trimesh.creation.icosphere(1), np.eye(4), 0.0, 1)

    def test_torch_inputs_are_accepted(self):
        a = render(None, [self.obj()], LIGHT, torch.from_numpy(intrinsics()), torch.eye(4), W, H)
        b = render(None, [self.obj()], LIGHT, intrinsics(), np.eye(4), W, H)
        assert np.array_equal(a.depth, b.depth)
        frame = a.to_frame(0, 0.0, intrinsics(), np.eye(4))
        assert frame.depth.shape == (H, W) and frame.masks.dtype == torch.int64 and frame.rgb.dtype == torch.uint8


class TestHuman:
    def test_mesh_changes_with_phase_and_is_periodic(self):
        m0, p0 = human_mesh(0.0)
        m1, p1 = human_mesh(0.25)
        m2, _ = human_mesh(1.0)
        assert len(m0.faces) == len(m1.faces) and np.array_equal(p0, p1)
        assert np.abs(m0.vertices - m1.vertices).max() > 0.1
        np.testing.assert_allclose(m0.vertices, m2.vertices, atol=1e-9)
        assert len(p0) == len(m0.faces) and set(np.unique(p0)) == set(range(len(HUMAN_PARTS)))

    @pytest.mark.parametrize("phase", [0.0, 0.13, 0.5, 0.8])
    def test_feet_on_the_floor(self, phase):
        mesh, part = human_mesh(phase, height=1.6)
        y = mesh.vertices[:, 1]
        assert abs(y.min()) < 1e-9
        lowest = np.unique(part[np.any(mesh.faces == np.argmin(y), axis=1)])
        assert {HUMAN_PARTS[i] for i in lowest} <= {"lower_leg_left", "lower_leg_right"}
        assert 1.5 < y.max() < 1.65
        ext = mesh.extents
        assert ext[0] < 0.7 and ext[2] < 1.0

    def test_walker_moves_along_its_path(self):
        w = HumanWalker(start=[-2.0, 0.0, 0.0], end=[2.0, 0.0, 0.0], speed=1.0)
        np.testing.assert_allclose(w.T_world_person(0.0)[:3, 3], [-2, 0, 0])
        np.testing.assert_allclose(w.T_world_person(4.0)[:3, 3], [2, 0, 0], atol=1e-12)
        T = w.T_world_person(1.0)
        np.testing.assert_allclose(T[:3, 2], [1, 0, 0], atol=1e-12)  # faces where it walks
        np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
        back = w.T_world_person(6.0)
        np.testing.assert_allclose(back[:3, 3], [0, 0, 0], atol=1e-12)
        np.testing.assert_allclose(back[:3, 2], [-1, 0, 0], atol=1e-12)
        assert w.phase(0.7) == pytest.approx(0.7 / (0.8 * 1.75))
        stop = HumanWalker(start=[0, 0, 0], end=[0, 0, 1], speed=1.0, loop=False)
        assert np.allclose(stop.T_world_person(5.0)[:3, 3], [0, 0, 1]) and stop.phase(5.0) == stop.phase(1.0)

    def test_human_is_rendered_with_its_class(self):
        room = Room()
        w = HumanWalker(start=[-1.0, 0.0, 1.0], end=[1.0, 0.0, 1.0], speed=1.0)
        chair = SceneObject(trimesh.creation.box((0.5, 0.9, 0.5)), pose(t=(-1.5, 0.45, 2.0)), 1.0, 1, "chair")
        T_wc = camera([0.0, 1.3, -1.8], [0.0, 0.9, 1.0])
        out = render(room, [chair, w.scene_object(0.5, 4)], random_lights(0), intrinsics(), T_wc, W, H)
        assert out.classes == {1: "chair", 4: "human"}
        assert (out.instance == 4).sum() > 100
