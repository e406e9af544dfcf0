r"""A ray-cast RGB-D renderer for synthetic dynamic scenes: a textured room, posed objects, point lights.

Each frame builds one combined triangle mesh (room + every object placed by its Sim(3)), with a per-face
instance id and part, and casts one ray per pixel (:func:`objmap.geometry.camera.pixel_rays`) through
:class:`objmap.geometry.mesh_raycast.MeshRayCaster` (Embree, trimesh's numpy intersector where it is missing).
Embree only picks the triangle; the hit itself is recomputed in float64 as the intersection of the pixel ray
with that triangle's plane, so depth is exact up to the mesh's own faceting. Building the scene
costs about 1 us per face (Embree's mesh construction), so a frame's BVH is rebuilt rather than cached.

Conventions are the project's: OpenCV camera (x right, y down, z forward), ``K`` the :math:`3 \times 3`
pinhole matrix with integer pixel coordinates at pixel centres, ``T_world_cam`` camera-to-world, depth the
camera z in metres with 0 for no return. An object's canonical point :math:`p` lands in the world at
:math:`T_{world,object}\,(s\,p)`. The room is y-up (floor at ``y = 0``).

Shading (linear, no gamma): every surface is Lambertian with a procedural albedo,

.. math::
    c = \rho(x) \odot \Big(a + \sum_l \frac{I_l \max(0, n \cdot \omega_l)}{\max(d_l, 0.1)^2}\, v_l\Big),

with ambient :math:`a`, light intensity :math:`I_l` (RGB), direction :math:`\omega_l` and distance
:math:`d_l` to light :math:`l`, and :math:`v_l \in \{0, 1\}` its visibility (one shadow ray per light when
``shadows=True``, else 1). The normal is the face normal (or the interpolated vertex normal of an object with
``smooth=True``), turned towards the camera, so back faces are shaded like front faces. :math:`c` is clipped
to ``[0, 1]`` and rounded to ``uint8``. The albedo :math:`\rho` of an object is its part colour modulated by
3D value noise and stripes evaluated at the hit point *in the object's canonical frame*, so the texture moves
with the object (which the photometric and colour-ICP baselines need); the room's is a function of the world
point (see :mod:`objmap.world.room`).

Depth noise (:class:`~objmap.world.depth_noise.DepthNoise`, off by default) follows a Kinect v1: axial noise of
Nguyen et al. (2012), disparity quantisation, dropouts at grazing angles and at depth edges, random holes and a
working range.

The lights are in :mod:`objmap.world.lights`, the textures in :mod:`objmap.world.textures`, the depth noise in
:mod:`objmap.world.depth_noise`; their names are importable from here too.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
import trimesh

from objmap.data.frame import Frame
from objmap.geometry.mesh_raycast import MeshRayCaster, ray_plane_hit
from objmap.world.arrays import _as_matrix, _dot, _generator, _norm, _pixel_rays, _rotate
from objmap.world.depth_noise import DepthNoise  # re-export
from objmap.world.lights import PointLight, random_lights  # re-export
from objmap.world.textures import default_part_colors, object_albedo, value_noise  # re-export

__all__ = [
    "PointLight",
    "random_lights",
    "SceneObject",
    "DepthNoise",
    "RenderOutput",
    "render",
    "value_noise",
    "object_albedo",
    "default_part_colors",
    "default_intrinsics",
]

_MIN_LIGHT_DISTANCE = 0.1  # metres; caps the inverse-square term for a light touching a surface
_SHADOW_EPS = 1e-3  # metres; shadow rays start this far off the surface, along the camera-facing normal


# ----------------------------------------------------------------------------------------------- checks
def _check_rigid(T: np.ndarray, name: str, atol: float = 1e-4) -> None:
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=atol) or np.linalg.det(R) < 0:
        raise ValueError(
            f"{name}: expected a rigid transform (orthonormal rotation with det +1; put the scale in `scale`)"
        )


def _check_size(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) <= 0:
        raise ValueError(f"{name}: expected a positive integer number of pixels, got {value!r}")
    return int(value)


def default_intrinsics(width: int = 320, height: int = 240, fov_x_deg: float = 60.0) -> np.ndarray:
    """A pinhole ``K`` :math:`(3, 3)` with square pixels, the given horizontal field of view, centred."""
    f = 0.5 * width / math.tan(math.radians(fov_x_deg) / 2)
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]], dtype=np.float64)


# --------------------------------------------------------------------------------------------- objects
@dataclass
class SceneObject:
    """An object of the scene: a canonical mesh placed in the world by a Sim(3).

    A canonical point ``p`` lands at ``T_world_object @ (scale * p)``.

    Attributes:
        mesh: the canonical mesh (any triangle mesh; not modified).
        T_world_object: :math:`(4, 4)` rigid object-to-world transform (numpy or torch).
        scale: the Sim(3) scale :math:`s > 0`.
        instance_id: its id in the instance image, ``>= 1`` (0 is the room/background), unique in a scene.
        cls: its class name, e.g. ``"chair"``.
        face_part: :math:`(F,)` int part index per face, or ``None`` for a single part 0.
        part_colors: :math:`(P, 3)` base RGB per part in ``[0, 1]``, or ``None`` for random colours drawn
            from ``texture_seed``.
        texture_seed: seed of the procedural texture (and of the default colours).
        texture_frequency: noise cells per canonical unit (the texture's scale in the canonical frame).
        smooth: shade with interpolated vertex normals instead of face normals.
    """

    mesh: trimesh.Trimesh
    T_world_object: Any
    scale: float = 1.0
    instance_id: int = 1
    cls: str = "object"
    face_part: np.ndarray | None = None
    part_colors: np.ndarray | None = None
    texture_seed: int = 0
    texture_frequency: float = 6.0
    smooth: bool = False

    def __post_init__(self):
        if not isinstance(self.mesh, trimesh.Trimesh) or len(self.mesh.faces) == 0:
            raise ValueError("mesh: expected a trimesh.Trimesh with at least one face")
        self.T_world_object = _as_matrix(self.T_world_object, 4, "T_world_object")
        _check_rigid(self.T_world_object, "T_world_object")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"scale: expected a positive Sim(3) scale, got {self.scale!r}")
        _check_instance_id(self.instance_id, "instance_id")
        n_faces = len(self.mesh.faces)
        if self.face_part is None:
            self.face_part = np.zeros(n_faces, dtype=np.int64)
        self.face_part = np.asarray(self.face_part).astype(np.int64).reshape(-1)
        if self.face_part.shape != (n_faces,) or self.face_part.min() < 0:
            raise ValueError(
                f"face_part: expected {n_faces} non-negative part indices (one per face), "
                f"got shape {list(self.face_part.shape)}"
            )
        n_parts = int(self.face_part.max()) + 1
        if self.part_colors is None:
            self.part_colors = default_part_colors(n_parts, self.texture_seed)
        self.part_colors = np.asarray(self.part_colors, dtype=np.float64)
        if self.part_colors.ndim != 2 or self.part_colors.shape[1] != 3 or len(self.part_colors) < n_parts:
            raise ValueError(
                f"part_colors: expected shape [P, 3] with P >= {n_parts} parts, got {list(self.part_colors.shape)}"
            )

    def world_vertices(self) -> np.ndarray:
        """The mesh's vertices :math:`(V, 3)` placed in the world."""
        R, t = self.T_world_object[:3, :3], self.T_world_object[:3, 3]
        return _rotate(self.scale * np.asarray(self.mesh.vertices, dtype=np.float64), R) + t

    def to_canonical(self, points_world: np.ndarray) -> np.ndarray:
        """World points :math:`(N, 3)` mapped by the inverse Sim(3) into the canonical frame."""
        R, t = self.T_world_object[:3, :3], self.T_world_object[:3, 3]
        return _rotate(points_world - t, R.T) / self.scale


def _check_instance_id(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) < 1:
        raise ValueError(f"{name}: expected an integer >= 1 (0 is the background/room), got {value!r}")
    return int(value)


# ---------------------------------------------------------------------------------------------- output
class RenderOutput(NamedTuple):
    r"""One rendered RGB-D frame (numpy arrays).

    Attributes:
        depth: :math:`(H, W)` float32 camera z in metres, 0 = no return (after noise, if any).
        rgb: :math:`(H, W, 3)` uint8.
        instance: :math:`(H, W)` int32, 0 for the room/background, else the object's ``instance_id``
            (ground truth: depth noise does not change it).
        classes: class name of every instance id visible in ``instance`` (0 excluded).
        normals: :math:`(H, W, 3)` float32 unit camera-frame normals turned towards the camera, 0 where no hit.
        depth_exact: :math:`(H, W)` float32 depth before noise (the same array as ``depth`` without noise).
    """

    depth: np.ndarray
    rgb: np.ndarray
    instance: np.ndarray
    classes: dict[int, str]
    normals: np.ndarray
    depth_exact: np.ndarray

    def to_frame(self, index: int, timestamp: float, K: Any, T_world_camera: Any | None = None) -> Frame:
        """This render as a :class:`~objmap.data.frame.Frame` of torch tensors (masks int64, K/pose float64)."""
        pose = None if T_world_camera is None else torch.from_numpy(_as_matrix(T_world_camera, 4, "T_world_camera"))
        return Frame(
            index=int(index),
            timestamp=float(timestamp),
            rgb=torch.from_numpy(np.ascontiguousarray(self.rgb)),
            depth=torch.from_numpy(np.ascontiguousarray(self.depth)),
            K=torch.from_numpy(_as_matrix(K, 3, "K")),
            T_world_camera=pose,
            masks=torch.from_numpy(self.instance.astype(np.int64)),
            instance_classes=dict(self.classes),
        )


# -------------------------------------------------------------------------------------------- renderer
def render(
    room: Any,
    objects: Sequence[SceneObject],
    lights: Sequence[PointLight],
    K: Any,
    T_world_cam: Any,
    width: int = 320,
    height: int = 240,
    noise: DepthNoise | None = None,
    rng: np.random.Generator | int | None = None,
    shadows: bool = False,
    ambient: float | Sequence[float] = 0.1,
) -> RenderOutput:
    r"""Render depth, colour and instances of a room with objects, seen by a pinhole camera.

    Args:
        room: a :class:`~objmap.world.room.Room` (anything with ``mesh``, ``face_material`` and
            ``albedo(points, material)``), or ``None`` for objects in empty space.
        objects: the :class:`SceneObject` s, with unique ``instance_id >= 1``.
        lights: the :class:`PointLight` s (may be empty: ambient only).
        K: :math:`(3, 3)` pinhole intrinsics (numpy or torch).
        T_world_cam: :math:`(4, 4)` rigid camera-to-world pose (numpy or torch).
        width, height: image size in pixels.
        noise: a :class:`DepthNoise` to apply to the depth, or ``None`` (default) for exact depth.
        rng: generator or seed for the noise (``None`` = seed 0, so a call is deterministic).
        shadows: cast one shadow ray per light and lit pixel through the same scene.
        ambient: ambient term, scalar or RGB.

    Returns:
        A :class:`RenderOutput`.

    Raises:
        ValueError: on an invalid argument (named in the message), e.g. a duplicate ``instance_id``.
    """
    W, H = _check_size(width, "width"), _check_size(height, "height")
    Kn = _as_matrix(K, 3, "K")
    T = _as_matrix(T_world_cam, 4, "T_world_cam")
    _check_rigid(T, "T_world_cam")
    objects = list(objects)
    seen: dict[int, int] = {}
    for i, obj in enumerate(objects):
        if not isinstance(obj, SceneObject):
            raise ValueError(f"objects[{i}]: expected a SceneObject, got {type(obj).__name__}")
        iid = _check_instance_id(obj.instance_id, f"objects[{i}].instance_id")
        if iid in seen:
            raise ValueError(f"objects[{i}].instance_id: {iid} is already used by objects[{seen[iid]}]")
        seen[iid] = i
    lights = list(lights)
    for i, light in enumerate(lights):
        if not isinstance(light, PointLight):
            raise ValueError(f"lights[{i}]: expected a PointLight, got {type(light).__name__}")
    amb = np.broadcast_to(np.asarray(ambient, dtype=np.float64), (3,))

    # One combined mesh: owner -1 = room, k = objects[k].
    verts, faces, owner, n_v = [], [], [], 0
    world_vertices = []
    if room is not None:
        rv, rf = np.asarray(room.mesh.vertices, np.float64), np.asarray(room.mesh.faces, np.int64)
        verts.append(rv)
        faces.append(rf)
        owner.append(np.full(len(rf), -1, np.int64))
        n_v += len(rv)
    for k, obj in enumerate(objects):
        wv = obj.world_vertices()
        world_vertices.append(wv)
        f = np.asarray(obj.mesh.faces, np.int64)
        verts.append(wv)
        faces.append(f + n_v)
        owner.append(np.full(len(f), k, np.int64))
        n_v += len(wv)

    depth = np.zeros(H * W, np.float64)
    instance = np.zeros(H * W, np.int32)
    normals_w = np.zeros((H * W, 3), np.float64)
    rgb = np.zeros((H * W, 3), np.float64)
    R, o = T[:3, :3], T[:3, 3]
    d_cam = _pixel_rays(Kn, H, W).reshape(-1, 3)  # unit camera z: the ray parameter is the depth
    d_world = _rotate(d_cam, R)

    if faces:
        V = np.concatenate(verts)
        F = np.concatenate(faces)
        face_owner = np.concatenate(owner)
        face_offset = np.concatenate([[0], np.cumsum([len(f) for f in faces])])
        caster = MeshRayCaster(V, F, o)
        tri = caster.first(o[None], d_world)
        pix = np.nonzero(tri >= 0)[0]
        tri = tri[pix]
        t, n = ray_plane_hit(V[F[tri]], o[None], d_world[pix])
        good = t > 0
        pix, tri, t, n = pix[good], tri[good], t[good], n[good]
        n /= np.maximum(_norm(n), 1e-300)[:, None]
        flip = np.where(_dot(n, d_world[pix]) > 0, -1.0, 1.0)[:, None]
        n_face = n * flip
        points = o + t[:, None] * d_world[pix]
        depth[pix] = t

        own = face_owner[tri]
        albedo = np.zeros((len(pix), 3))
        shade_n = n_face.copy()
        if room is not None:
            sel = own == -1
            if sel.any():
                mat = np.asarray(room.face_material)[tri[sel] - face_offset[0]]
                albedo[sel] = room.albedo(points[sel], mat)
        for k, obj in enumerate(objects):
            sel = np.nonzero(own == k)[0]
            if len(sel) == 0:
                continue
            local = tri[sel] - face_offset[(1 if room is not None else 0) + k]
            instance[pix[sel]] = obj.instance_id
            albedo[sel] = object_albedo(
                obj.to_canonical(points[sel]),
                obj.face_part[local],
                obj.part_colors,
                obj.texture_seed,
                obj.texture_frequency,
            )
            if obj.smooth:
                shade_n[sel] = _smooth_normals(obj, world_vertices[k], local, points[sel], flip[sel])

        per_light = []
        for light in lights:
            to_l = light.position - points
            dist = _norm(to_l)
            w = to_l / np.maximum(dist, 1e-12)[:, None]
            cos = _dot(shade_n, w)
            # A light behind the geometric face does not reach it, whatever the interpolated normal says.
            lit = (cos > 0) & (_dot(n_face, w) > 0)
            per_light.append((light, dist, w, cos, lit))
        if shadows and per_light:
            # All shadow rays of all lights in one cast through the same scene.
            idx = [np.nonzero(lit)[0] for *_, lit in per_light]
            so = np.concatenate([points[i] + _SHADOW_EPS * n_face[i] for i in idx])
            sd = np.concatenate([w[i] for (_, _, w, _, _), i in zip(per_light, idx)])
            far = np.concatenate([dist[i] for (_, dist, _, _, _), i in zip(per_light, idx)])
            occluded = caster.occluded(so, sd, far - _SHADOW_EPS) if len(so) else np.zeros(0, bool)
            start = 0
            for (*_, lit), i in zip(per_light, idx):
                lit[i[occluded[start : start + len(i)]]] = False
                start += len(i)
        light_sum = np.zeros((len(pix), 3))
        for light, dist, _, cos, lit in per_light:
            gain = np.where(lit, cos, 0.0) / np.maximum(dist, _MIN_LIGHT_DISTANCE) ** 2
            light_sum += gain[:, None] * light.intensity[None]
        rgb[pix] = albedo * (amb[None] + light_sum)
        normals_w[pix] = shade_n

    depth_exact = depth.reshape(H, W).astype(np.float32)
    normals_cam = _rotate(normals_w, R.T).reshape(H, W, 3).astype(np.float32)
    rgb8 = np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8).reshape(H, W, 3)
    instance = instance.reshape(H, W)
    depth_out = depth_exact if noise is None else noise.apply(depth_exact, normals_cam, _generator(rng), Kn)
    visible = set(np.unique(instance).tolist()) - {0}
    classes = {obj.instance_id: obj.cls for obj in objects if obj.instance_id in visible}
    return RenderOutput(depth_out, rgb8, instance, classes, normals_cam, depth_exact)


def _smooth_normals(
    obj: SceneObject, world_vertices: np.ndarray, local_faces: np.ndarray, points: np.ndarray, flip: np.ndarray
) -> np.ndarray:
    """Barycentric interpolation of the object's vertex normals (rotated into the world), camera-facing."""
    f = np.asarray(obj.mesh.faces, np.int64)[local_faces]
    a, b, c = world_vertices[f[:, 0]], world_vertices[f[:, 1]], world_vertices[f[:, 2]]
    v0, v1, v2 = b - a, c - a, points - a
    d00, d01, d11 = _dot(v0, v0), _dot(v0, v1), _dot(v1, v1)
    d20, d21 = _dot(v2, v0), _dot(v2, v1)
    den = np.where(np.abs(d00 * d11 - d01 * d01) > 0, d00 * d11 - d01 * d01, 1.0)
    wb = (d11 * d20 - d01 * d21) / den
    wc = (d00 * d21 - d01 * d20) / den
    wa = 1.0 - wb - wc
    vn = _rotate(np.asarray(obj.mesh.vertex_normals, np.float64), obj.T_world_object[:3, :3])
    n = wa[:, None] * vn[f[:, 0]] + wb[:, None] * vn[f[:, 1]] + wc[:, None] * vn[f[:, 2]]
    # The winding's face normal decides the side; vertex normals follow the same orientation.
    fn = np.cross(v0, v1)
    sign = np.where(_dot(n, fn) < 0, -1.0, 1.0)[:, None]
    n = n * sign * flip
    return n / np.maximum(_norm(n), 1e-12)[:, None]
