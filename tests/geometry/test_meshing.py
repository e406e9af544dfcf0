"""The one marching-cubes helper (objmap.geometry.meshing): a sphere's SDF on a grid gives the sphere."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from skimage.measure import marching_cubes as skimage_marching_cubes

from objmap.geometry.meshing import marching_cubes, occupancy_mesh

R = 0.3
CENTRE = np.array([0.05, -0.02, 0.01])
ORIGIN = np.array([-0.4, -0.45, -0.38])


def sphere_field(spacing, origin=ORIGIN, extent: float = 0.85, centre=CENTRE, radius: float = R) -> np.ndarray:
    """The sphere's SDF at the points ``origin + (i, j, k) * spacing`` of a grid covering ``extent`` a side."""
    spacing = np.broadcast_to(np.asarray(spacing, dtype=np.float64), (3,))
    n = np.ceil(extent / spacing).astype(int)
    idx = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), -1)
    return np.linalg.norm(origin + idx * spacing - centre, axis=-1) - radius


@pytest.mark.parametrize("spacing", [0.02, (0.02, 0.03, 0.015)], ids=["isotropic", "anisotropic"])
def test_the_vertices_lie_on_the_sphere_with_spacing_and_origin_honoured(spacing):
    mesh = marching_cubes(sphere_field(spacing), 0.0, spacing=spacing, origin=ORIGIN)
    assert len(mesh.faces) > 1000
    off = np.abs(np.linalg.norm(mesh.vertices - CENTRE, axis=1) - R)
    assert off.max() < 0.05 * np.min(spacing)  # linear interpolation of an exact SDF: a small fraction of a voxel
    assert np.allclose(mesh.vertices.mean(0), CENTRE, atol=0.1 * np.min(spacing))
    assert mesh.is_watertight


def test_a_scalar_origin_shifts_every_axis():
    f = sphere_field(0.02, origin=np.zeros(3), centre=np.full(3, 0.4))
    a = marching_cubes(f, spacing=0.02)
    b = marching_cubes(f, spacing=0.02, origin=-0.4)
    assert np.array_equal(b.vertices, a.vertices - 0.4) and np.array_equal(a.faces, b.faces)
    assert np.abs(np.linalg.norm(b.vertices, axis=1) - R).max() < 0.001


def test_descent_winds_outward_for_an_sdf_and_ascent_for_a_logit():
    f = sphere_field(0.02)
    sdf = marching_cubes(f, spacing=0.02, origin=ORIGIN, gradient_direction="descent")
    logit = marching_cubes(-f, spacing=0.02, origin=ORIGIN, gradient_direction="ascent")
    inward = marching_cubes(-f, spacing=0.02, origin=ORIGIN, gradient_direction="descent")
    ball = 4 / 3 * np.pi * R**3
    for mesh in (sdf, logit):
        assert mesh.volume == pytest.approx(ball, rel=0.01)
        outward = np.einsum("ij,ij->i", mesh.face_normals, mesh.triangles_center - CENTRE)
        assert (outward > 0).all()
    assert inward.volume == pytest.approx(-ball, rel=0.01)  # descent on a logit: towards increasing, inward


def test_a_level_other_than_zero():
    f = sphere_field(0.02)
    mesh = marching_cubes(f + 0.1, 0.1, spacing=0.02, origin=ORIGIN)
    assert np.abs(np.linalg.norm(mesh.vertices - CENTRE, axis=1) - R).max() < 0.001


@pytest.mark.parametrize(
    "field",
    [np.ones((5, 5, 5)), -np.ones((5, 5, 5)), np.pad(np.zeros((1, 1, 1)), 2, constant_values=1.0)],
    ids=["above", "below", "touching"],
)
def test_no_crossing_gives_an_empty_mesh(field):
    mesh = marching_cubes(field, 0.0, spacing=0.1, origin=-1.0)
    assert len(mesh.vertices) == 0 and len(mesh.faces) == 0


@pytest.mark.parametrize("direction", ["descent", "ascent"])
@pytest.mark.parametrize(
    "spacing, origin",
    [((0.02, 0.03, 0.015), ORIGIN), ((1.0, 1.0, 1.0), 0.0), ((0.02,) * 3, -0.5)],
    ids=["per-axis", "index-units", "scalar-origin"],
)
def test_the_same_vertices_and_faces_as_skimage_plus_the_origin(spacing, origin, direction):
    """What the callers computed before the helper, bit for bit (float64 with a spacing, float32 without)."""
    f = sphere_field((0.02, 0.03, 0.015)).astype(np.float32)
    v, faces, _, _ = skimage_marching_cubes(f, 0.0, spacing=spacing, gradient_direction=direction)
    mesh = marching_cubes(f, 0.0, spacing=spacing, origin=origin, gradient_direction=direction)
    assert np.array_equal(mesh.vertices, v + origin) and np.array_equal(mesh.faces, faces)


def test_a_tensor_field_is_taken_as_its_values():
    f = sphere_field(0.02)
    a = marching_cubes(f, spacing=0.02, origin=ORIGIN)
    b = marching_cubes(torch.from_numpy(f), spacing=0.02, origin=ORIGIN)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="field: expected a 3-D grid"):
        marching_cubes(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="field: expected a 3-D grid"):
        marching_cubes(np.zeros((1, 4, 4)))
    with pytest.raises(ValueError, match="gradient_direction: expected one of descent, ascent"):
        marching_cubes(sphere_field(0.05), gradient_direction="up")


def test_occupancy_mesh_of_a_ball_logit():
    mesh = occupancy_mesh(lambda p: 20 * (R - p.norm(dim=-1)), 1.0, 32)
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * R**3, rel=0.03)
    assert np.abs(np.linalg.norm(mesh.vertices, axis=1) - R).max() < 1.0 / 32
    assert len(occupancy_mesh(lambda p: -1 - p.norm(dim=-1), 1.0, 16).faces) == 0
