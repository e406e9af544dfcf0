"""MaskCaster against the scene renderer (objmap.world.render): the same instance image for two chairs that
occlude each other, a chair straddling the camera plane, and a cached structure that follows a new mesh."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from objmap.geometry.mesh_raycast import MeshRayCaster, ray_plane_hit
from objmap.tracking.masks import MaskCaster
from objmap.tracking.objects import pose_to_sim3
from objmap.world.render import SceneObject, default_intrinsics, render
from objmap.world.shapes.chairs import make_chair

W, H = 160, 120


def _T(yaw_deg: float, t) -> np.ndarray:
    a = np.radians(yaw_deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[:3, 3] = t
    return T


@pytest.fixture(scope="module")
def chairs():
    return [make_chair(3).mesh, make_chair(11).mesh]


def _compare(meshes, poses, scales, T_wc, K):
    scene = [SceneObject(m, T, scale=s, instance_id=i + 1) for i, (m, T, s) in enumerate(zip(meshes, poses, scales))]
    inst = np.asarray(render(None, scene, [], K, T_wc, W, H).instance)
    items = []
    for i, (m, T, s) in enumerate(zip(meshes, poses, scales)):
        T_co = np.linalg.inv(T_wc) @ T
        items.append((i, m, pose_to_sim3(torch.as_tensor(T_co), s)))
    masks = MaskCaster().masks(items, K, H, W)
    return inst, masks


def test_two_chairs_one_behind_the_other(chairs):
    K = default_intrinsics(W, H)
    T_wc = np.eye(4)
    poses = [_T(30, [0.1, 0.05, 2.2]), _T(-60, [-0.25, 0.0, 3.0])]
    inst, masks = _compare(chairs, poses, [1.0, 1.2], T_wc, K)
    assert masks.shape == (2, H, W)
    for i in range(2):
        ref = torch.as_tensor(inst == i + 1)
        assert ref.sum() > 150
        # the same pixels up to a few on silhouette edges (the renderer's float32 scene is camera-centred)
        assert int((masks[i] ^ ref).sum()) <= max(3, int(0.005 * ref.sum())), i
    assert not (masks[0] & masks[1]).any()
    assert (inst == 2).sum() < MaskCaster().masks(
        [(1, chairs[1], pose_to_sim3(torch.as_tensor(poses[1]), 1.2))], K, H, W
    )[0].sum()  # chair 1 hides part of chair 2


def test_camera_inside_the_cube_and_behind(chairs):
    K = default_intrinsics(W, H)
    # the canonical cube straddles the camera plane: the whole image is cast
    inst, masks = _compare(chairs[:1], [_T(0, [0.0, 0.0, 0.45])], [1.0], np.eye(4), K)
    assert int((masks[0] ^ torch.as_tensor(inst == 1)).sum()) <= 5
    # entirely behind the camera: nothing
    A = pose_to_sim3(torch.as_tensor(_T(0, [0.0, 0.0, -3.0])), 1.0)
    assert not MaskCaster().masks([(0, chairs[0], A)], K, H, W).any()


def test_cached_structure_follows_a_new_mesh(chairs):
    K = default_intrinsics(W, H)
    A = pose_to_sim3(torch.as_tensor(_T(0, [0.0, 0.0, 2.5])), 1.0)
    mc = MaskCaster()
    first = mc.masks([(7, chairs[0], A)], K, H, W)[0]
    box = trimesh.creation.box(extents=(0.4, 0.4, 0.4))
    second = mc.masks([(7, box, A)], K, H, W)[0]
    assert not torch.equal(first, second)
    again = MaskCaster().masks([(0, box, A)], K, H, W)[0]
    assert torch.equal(second, again)
    assert mc.masks([(7, None, A)], K, H, W).shape == (1, H, W)


def test_mask_equals_a_cast_of_the_whole_inverse_intrinsics_grid(chairs):
    """Casting only the cube's pixel box, with ``geometry.camera`` rays, gives exactly the mask of casting every
    pixel's ``K^-1 [u, v, 1]`` ray in the canonical frame."""
    K = default_intrinsics(W, H)
    A = pose_to_sim3(torch.as_tensor(_T(25, [0.1, -0.05, 2.0])), 1.1)
    mask = MaskCaster().masks([(0, chairs[0], A)], K, H, W)[0]
    A = A.numpy()
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    d = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], -1) @ np.linalg.inv(K).T @ A[:3, :3].T
    V, F = np.asarray(chairs[0].vertices, np.float64), np.asarray(chairs[0].faces, np.int64)
    tri = MeshRayCaster(V, F, np.zeros(3)).first(A[None, :3, 3], d)
    ref = np.zeros(H * W, bool)
    hit = np.nonzero(tri >= 0)[0]
    ref[hit] = ray_plane_hit(V[F[tri[hit]]], A[None, :3, 3], d[hit])[0] > 0
    assert ref.sum() > 150
    assert torch.equal(mask, torch.as_tensor(ref.reshape(H, W)))


def test_the_cast_depth_is_the_renderers(chairs):
    """``masks_and_depth``: the depth of the nearest model surface at each pixel is the scene renderer's
    noise-free depth there (two chairs, one hiding part of the other), and inf where no model is hit."""
    K = default_intrinsics(W, H)
    T_wc = np.eye(4)
    poses = [_T(30, [0.1, 0.05, 2.2]), _T(-60, [-0.25, 0.0, 3.0])]
    scene = [
        SceneObject(m, T, scale=s, instance_id=i + 1) for i, (m, T, s) in enumerate(zip(chairs, poses, [1.0, 1.2]))
    ]
    out = render(None, scene, [], K, T_wc, W, H)
    ref = torch.as_tensor(np.asarray(out.depth), dtype=torch.float64)
    items = [(i, m, pose_to_sim3(torch.as_tensor(T), s)) for i, (m, T, s) in enumerate(zip(chairs, poses, [1.0, 1.2]))]
    masks, z = MaskCaster().masks_and_depth(items, K, H, W)
    hit = masks.any(0)
    both = hit & torch.as_tensor(np.asarray(out.instance) > 0)
    assert int(both.sum()) > 300
    assert float((z[both] - ref[both]).abs().median()) < 1e-4
    assert bool(torch.isinf(z[~hit]).all())
