r"""Object pose and shape estimation with the learned networks (Sec. III-C of the paper).

The pose of an object in a frame is kept as :math:`P = (T_{C,O}\,\mathrm{diag}(s))^{-1}`, the Sim(3) map from
camera points to the object's canonical frame, :math:`v = P x_C` (canonical shapes have a unit bounding-box
diagonal, so :math:`s` is the object's metric diagonal). It is updated on the left,
:math:`P \leftarrow \exp(\delta) P`, by :func:`objmap.optim.solve`: ``pose_dof=7`` estimates the scale too (a new
object), ``pose_dof=6`` keeps it (an object already mapped: its scale is fixed, its rigid pose may move).

- **Initialisation** (eq. nocs_regression, init loss): :math:`F_n` regresses canonical coordinates and confidences
  of the back-projected mask points; weighted Umeyama gives :math:`s, R, t`; :math:`z_0 = z_1 = 0`.
- **Coarse estimation** (eq. coarse_loss): pose and :math:`z_0` minimise
  :math:`\lambda_s E_{SDF} + \lambda_{r0} E_{render} + \lambda_{z0}\lVert z_0\rVert^2` with :math:`F_0`:
  SDF residuals :math:`F_0(P x, z_0)` on mask points, rendering residuals on sparse rays of the object's 2D box
  (occupancy from the SDF, eq. sdf_to_occ), the code prior.
- **Dense refinement** (eq. fine loss): pose and :math:`z_1` minimise
  :math:`\lambda_o E_{occ} + \lambda_{r1} E_{render} + \lambda_{z1}\lVert z_1\rVert^2` with :math:`F_1`
  conditioned on the object's fused TSDF: occupancy residuals on the mask points (target 0.5: the surface) and
  on free-space samples in front of the measured depth (target 0), rendering residuals with :math:`F_1`'s
  occupancy, the code prior.

Gauss–Newton needs squared residuals, so :math:`E_{occ}` enters as :math:`(o_v - o^*_v)^2` rather than the
binary cross-entropy the networks were trained with: both vanish at the same occupancy, and the squared form
keeps the normal equations well posed. The sums of eq. sdf_loss and render_loss are taken as sums of squares,
divided by the number of residuals, so that the paper's :math:`\lambda` s weigh mean errors whatever the number
of sampled points and rays.

Rays: for the rendering terms the measured depth of a pixel in the object's mask is the target; a pixel of the
box outside the mask whose depth lies behind the object's box (background seen past it) is a free-space ray
whose target is the far bound; other pixels (occluders in front) are not used.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn

from objmap.geometry.aabb import ray_aabb
from objmap.geometry.camera import backproject_depth
from objmap.networks.nocs import NocsInit, rotation_angle
from objmap.optim.problem import ResidualBlock
from objmap.optim.solver import SolverInfo, SolverParams, solve
from objmap.rendering.loss import RenderLoss
from objmap.rendering.occupancy import SdfToOccupancy
from objmap.rendering.raymarch import RayMarcher
from objmap.rendering.rays import RayBundle
from objmap.runtime import AUTOCAST_CHOICES, resolve_autocast

__all__ = [
    "ObjectEstimatorConfig",
    "ObjectObservation",
    "observe",
    "ObjectEstimator",
    "sim3_to_pose",
    "pose_to_sim3",
]

#: Half side of the canonical cube the networks know (the completion volume is a cube of side 1.1).
CANONICAL_HALF = 0.55


@dataclass
class ObjectEstimatorConfig:
    """Settings of :class:`ObjectEstimator` (defaults: the paper's, Sec. IV-A, where it gives them).

    Attributes:
        sigma: SDF-to-occupancy transition :math:`\\sigma` (eq. sdf_to_occ), canonical units. The paper's 0.05
            is for DeepSDF's unit-sphere normalisation and 10x denser GPU sampling; with 16 samples a ray, 0.05 of
            our unit-diagonal frame biases the rendered depth by centimetres (measured in
            ``tests/tracking/test_object_estimation.py``' scene), so the default is 0.01.
        lambda_s, lambda_r0, lambda_z0: weights of the coarse cost (eq. coarse_loss).
        lambda_o, lambda_r1, lambda_z1: weights of the dense cost (eq. fine loss).
        n_points: mask points used by the SDF and occupancy residuals.
        n_free: free-space samples (dense refinement).
        free_margin: free samples end this far (metres) in front of the measured depth.
        n_rays: sparse rays of the object's 2D box for the rendering residuals.
        n_samples: samples per ray.
        render_band: a ray with a measured depth :math:`\tilde D` is sampled in
            :math:`[\tilde D - b, \tilde D + b]` (metres) and a ray the model misses renders :math:`\tilde D + b`,
            so its residual is bounded by :math:`b`; free-space rays span the object's box.
        box_pad: the rays' near/far come from the canonical cube padded by this factor.
        coarse_iters, dense_iters: Gauss–Newton (Levenberg–Marquardt) iterations, at most.
        dense_max_rotation_deg, dense_max_translation: the dense refinement is a local correction of the
            coarse pose; one that turns the object by more than ``dense_max_rotation_deg`` degrees or moves it
            by more than ``dense_max_translation`` of its size (canonical units) has diverged, and
            :meth:`ObjectEstimator.refine` returns its start (pose and code) instead. Measured (2026-12-25, the
            64^3 default) on 100 frames of two tracking-preset chairs at frame gap 4 and on demo seed 0 (88
            refinements): the dense steps' largest 5.0 degrees and 0.03 of the size (99th percentiles 3.9 and
            3.1 degrees), and one divergence of 178 degrees and 0.33 (a thin metal chair, its coarse pose 40
            degrees off). ``None`` turns a bound off.
        rel_tol: a solve stops early once a step lowers the cost by at most this fraction of it (an object
            whose predicted pose already fits converges in fewer iterations).
        init_points: points fed to :math:`F_n`.
        f0_autocast: ``"bf16"`` evaluates :math:`F_0` (the coarse residuals and their ``torch.func`` Jacobians)
            under bfloat16 autocast, ``"none"`` in float32, ``"auto"`` (default) bf16 only where the device
            runs it natively (:func:`objmap.runtime.native_bf16`); the solver still forms the normal equations
            in float64. Measured per object on demo frames: on a CPU with native bf16, 0.30 -> 0.23 s (the
            pose the same to 1e-3 of the object's size); on a 2-core AMD EPYC with AVX2 only (bf16 emulated),
            0.31 s in float32 against 8.5 s under bf16 (``bench/bench_precision.py``). :math:`F_1` stays
            float32 (no faster under bf16: its cost is the trilinear feature lookup, not the small decoder).
        min_points: fewer valid mask points than this: no estimate (the object is not observed).
    """

    sigma: float = 0.01
    lambda_s: float = 100.0
    lambda_r0: float = 2.5
    lambda_z0: float = 5.0
    lambda_o: float = 100.0
    lambda_r1: float = 1.0
    lambda_z1: float = 1.0
    n_points: int = 256
    n_free: int = 128
    free_margin: float = 0.03
    n_rays: int = 64
    n_samples: int = 16
    box_pad: float = 1.1
    render_band: float = 0.1
    coarse_iters: int = 5
    dense_iters: int = 3
    dense_max_rotation_deg: float | None = 20.0
    dense_max_translation: float | None = 0.1
    rel_tol: float = 1e-8
    init_points: int = 1024
    f0_autocast: str = "auto"
    min_points: int = 50

    def __post_init__(self) -> None:
        if self.f0_autocast not in AUTOCAST_CHOICES:
            raise ValueError(f"f0_autocast: expected one of {', '.join(AUTOCAST_CHOICES)}, got {self.f0_autocast!r}")
        for name in ("dense_max_rotation_deg", "dense_max_translation"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and value > 0):
                raise ValueError(f"{name}: expected a number > 0 or null (no bound), got {value!r}")


class ObjectObservation(NamedTuple):
    r"""What one frame says about one object (camera frame, metres).

    Attributes:
        points: :math:`(N, 3)` back-projected points of the object's mask (valid depth only).
        ray_dirs: :math:`(M, 3)` directions (unit z) of sampled pixels of the object's 2D box.
        ray_depth: :math:`(M,)` target depth of each ray (measured depth, or ``inf`` for a free-space ray:
            the far bound is used).
        free: :math:`(F, 3)` free-space points in front of measured surfaces of the mask.
    """

    points: torch.Tensor
    ray_dirs: torch.Tensor
    ray_depth: torch.Tensor
    free: torch.Tensor


def sim3_to_pose(P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    r"""``(T_C_O (4, 4) rigid, s)`` from :math:`P = (T_{C,O}\,\mathrm{diag}(s))^{-1}`."""
    A = torch.linalg.inv(P)
    s = torch.linalg.det(A[:3, :3]).abs() ** (1.0 / 3.0)
    T = A.clone()
    T[:3, :3] = A[:3, :3] / s
    return T, s


def pose_to_sim3(T_C_O: torch.Tensor, s: float | torch.Tensor) -> torch.Tensor:
    r""":math:`P = (T_{C,O}\,\mathrm{diag}(s))^{-1}` (camera points to canonical points)."""
    A = T_C_O.clone()
    A[:3, :3] = A[:3, :3] * s
    return torch.linalg.inv(A)


def _subsample(x: torch.Tensor, n: int, g: torch.Generator) -> torch.Tensor:
    if len(x) <= n:
        return x
    return x[torch.randperm(len(x), generator=g).to(x.device)[:n]]


def observe(
    depth: torch.Tensor,
    K: torch.Tensor,
    mask: torch.Tensor,
    cfg: ObjectEstimatorConfig,
    P: torch.Tensor | None = None,
    seed: int = 0,
) -> ObjectObservation | None:
    r"""Sample an :class:`ObjectObservation` of one object from a frame.

    Args:
        depth: :math:`(H, W)` metres (0 / NaN: no measurement).
        K: :math:`(3, 3)` intrinsics.
        mask: :math:`(H, W)` bool, the object's pixels.
        cfg: sample counts.
        P: the object's current camera-to-canonical Sim(3); with it, box pixels outside the mask whose depth
            lies behind the object's box become free-space rays.
        seed: sampling seed (deterministic per frame).

    Returns:
        ``None`` when the mask has fewer than ``cfg.min_points`` valid depths.
    """
    g = torch.Generator().manual_seed(seed)
    d = torch.nan_to_num(depth.to(torch.float64), nan=0.0, posinf=0.0)
    pts, valid = backproject_depth(d, K.to(device=d.device, dtype=torch.float64))
    obj = mask & valid
    n_obj = int(obj.sum())
    if n_obj < cfg.min_points:
        return None
    points = _subsample(pts[obj], cfg.n_points, g)
    # free space: along the rays of mask pixels, between 40% of the depth and the depth minus a margin
    rays_obj = _subsample(pts[obj], cfg.n_free, g)
    frac = torch.rand(len(rays_obj), 1, generator=g, dtype=torch.float64).to(d.device)
    z = rays_obj[:, 2:3]
    z_free = 0.4 * z + frac * (0.6 * z - cfg.free_margin).clamp_min(0)
    free = rays_obj / z * z_free
    # rays of the 2D box
    vs, us = torch.nonzero(mask, as_tuple=True)
    v0, v1, u0, u1 = int(vs.min()), int(vs.max()), int(us.min()), int(us.max())
    box = torch.zeros_like(mask)
    box[v0 : v1 + 1, u0 : u1 + 1] = True
    Kinv = torch.linalg.inv(K.to(device=d.device, dtype=torch.float64))
    target = torch.full(depth.shape, float("nan"), dtype=torch.float64, device=d.device)
    target[obj] = d[obj]
    if P is not None:
        # background seen past the object: depth behind the far side of the object's (padded) box
        cand = box & ~mask & valid
        if cand.any():
            vv, uu = torch.nonzero(cand, as_tuple=True)
            dirs = torch.stack([uu.double(), vv.double(), torch.ones_like(uu, dtype=torch.float64)], -1) @ Kinv.T
            _, far, hit = _box_bounds(P, dirs, cfg.box_pad)
            behind = (~hit) | (d[vv, uu] > far)
            t = target[vv, uu]
            t[behind] = float("inf")
            target[vv, uu] = t
    usable = torch.nonzero(box & ~torch.isnan(target))
    if len(usable) == 0:
        return None
    pick = usable[torch.randperm(len(usable), generator=g).to(usable.device)[: cfg.n_rays]]
    vv, uu = pick[:, 0], pick[:, 1]
    ray_dirs = torch.stack([uu.double(), vv.double(), torch.ones_like(uu, dtype=torch.float64)], -1) @ Kinv.T
    return ObjectObservation(points, ray_dirs, target[vv, uu], free)


def _box_bounds(P: torch.Tensor, dirs: torch.Tensor, pad: float):
    """Near/far camera depths (rays from the camera centre, unit z) through the canonical cube under ``P``."""
    o = P[:3, 3].expand_as(dirs)
    dv = dirs @ P[:3, :3].T
    half = torch.full((3,), CANONICAL_HALF * pad, dtype=P.dtype, device=P.device)
    near, far, hit = ray_aabb(o, dv, -half, half)
    return near.clamp_min(1e-3), far, hit


class ObjectEstimator(nn.Module):
    r"""Initialise, coarsely estimate and densely refine an object's pose and codes.

    It is composed of the pipeline's stage modules, and its residuals are functions of them (a setting changed
    on a stage changes the solve):

    - ``init``: :class:`~objmap.networks.nocs.NocsInit` (:math:`F_n` and the weighted Umeyama solve);
    - ``to_occupancy``: :class:`~objmap.rendering.occupancy.SdfToOccupancy` (:math:`\sigma`, eq. sdf_to_occ),
      the occupancy of :math:`F_0`'s SDF for the coarse rendering term;
    - ``marcher``: :class:`~objmap.rendering.raymarch.RayMarcher` (the expected depth of a ray, eq.
      render_loss), for both rendering terms;
    - ``render_loss``: :class:`~objmap.rendering.loss.RenderLoss`, whose :meth:`~RenderLoss.residuals` are the
      rendering residuals Gauss–Newton minimises.

    The solver differentiates the residual functions with ``torch.func`` (see :func:`objmap.optim.solve`).

    Args:
        nocs: :math:`F_n` (``objmap.networks.nocs.NocsNet``), or ``None`` where nothing is initialised.
        deepsdf: :math:`F_0` (``objmap.networks.deepsdf.DeepSDF``).
        completion: :math:`F_1` (``objmap.networks.completion.CompletionNet``).
        cfg: :class:`ObjectEstimatorConfig`.
    """

    def __init__(self, nocs, deepsdf, completion, cfg: ObjectEstimatorConfig | None = None) -> None:
        super().__init__()
        self.nocs, self.deepsdf, self.completion = nocs, deepsdf, completion
        self.cfg = cfg or ObjectEstimatorConfig()
        self.init = NocsInit(nocs) if nocs is not None else None
        self.to_occupancy = SdfToOccupancy(self.cfg.sigma)
        self.marcher = RayMarcher(self.cfg.n_samples)
        self.render_loss = RenderLoss(reduction="mean", kind="l2")
        self.z0_dim = int(deepsdf.config.get("latent_dim", 64))
        self.z1_dim = int(completion.config.get("latent_dim", 32))
        param = next(iter(deepsdf.parameters()), None) if hasattr(deepsdf, "parameters") else None
        dev = param.device if param is not None else torch.device("cpu")
        #: the autocast in force for F0 (``cfg.f0_autocast`` resolved for the network's device)
        self.f0_autocast = resolve_autocast(self.cfg.f0_autocast, dev)

    # -------------------------------------------------------------------------------------- initialisation
    @torch.no_grad()
    def initialise(self, points: torch.Tensor, seed: int = 0) -> torch.Tensor:
        r"""Camera-to-canonical Sim(3) :math:`P` (4, 4) float64 from mask points (N, 3): F_n + Umeyama."""
        g = torch.Generator().manual_seed(seed)
        x = _subsample(points, self.cfg.init_points, g).to(torch.float32)
        s, R, t = self.init(x[None])[:3]
        T = torch.eye(4, dtype=torch.float64, device=R.device)
        T[:3, :3], T[:3, 3] = R[0].double(), t[0].double()
        return pose_to_sim3(T, s[0].double())

    def _ray_data(self, P: torch.Tensor, obs: ObjectObservation) -> torch.Tensor | None:
        near, far, hit = _box_bounds(P, obs.ray_dirs, self.cfg.box_pad)
        free = torch.isinf(obs.ray_depth)
        target = torch.where(free, far, obs.ray_depth)
        # rays with a measured surface are sampled in a band around it (unbiased enough with few samples)
        band = self.cfg.render_band
        near = torch.where(free, near, torch.maximum(near, target - band))
        far = torch.where(free, far, target + band)
        keep = hit & (far > near)
        if not keep.any():
            return None
        return torch.cat([obs.ray_dirs, near[:, None], far[:, None], target[:, None]], -1)[keep]

    def render_residual(self, occ_fn, P: torch.Tensor, z: torch.Tensor, ray: torch.Tensor) -> torch.Tensor:
        r"""The rendering residual :math:`D - \tilde D` (1,) of one ray ``[dir (3), near, far, target]``.

        ``self.marcher`` renders the expected depth of ``occ_fn(v, z)`` (canonical points :math:`(M, 3)` to
        occupancies :math:`(M,)`) along the camera ray, its samples mapped to the canonical frame by ``P``;
        ``self.render_loss`` gives the residual. Written for one ray, ``torch.func``-friendly (the solver
        vmaps it).
        """
        rays = RayBundle(torch.zeros_like(ray[None, :3]), ray[None, :3], ray[3:4], ray[4:5])

        def occupancy(x):  # camera points (1, S, 3) -> (1, S)
            v = x @ P[:3, :3].T + P[:3, 3]
            return occ_fn(v.reshape(-1, 3), z).reshape(x.shape[:-1])

        depth = self.marcher(occupancy, rays).depth
        return self.render_loss.residuals(depth, ray[5:6])[0]

    # -------------------------------------------------------------------------------------- coarse
    def coarse(
        self, P: torch.Tensor, z0: torch.Tensor, obs: ObjectObservation, pose_dof: int = 6, iters: int | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, SolverInfo]:
        """Coarse estimation (eq. coarse_loss) from ``P`` (4, 4) and ``z0`` (D0,); returns ``(P, z0, info)``."""
        params = SolverParams(max_iters=iters or self.cfg.coarse_iters, rel_tol=self.cfg.rel_tol)
        return solve(self.coarse_blocks(P, obs), P, z0.double(), pose_dof=pose_dof, params=params)

    @torch.no_grad()
    def sdf_misfit(self, P: torch.Tensor, z0: torch.Tensor, points: torch.Tensor, clamp: float = 0.1) -> float:
        r"""How badly :math:`F_0`'s surface with code ``z0`` fits camera ``points`` :math:`(N, 3)` placed by ``P``:
        the mean of :math:`\min(|F_0(P x, z_0)|, c)` (canonical units, ``clamp`` :math:`c` so that outliers count
        once), the SDF term of eq. coarse_loss without its weight; used to choose a coarse solve's start."""
        net, bf16 = self.deepsdf, self.f0_autocast == "bf16"
        v = points.to(P.dtype) @ P[:3, :3].T + P[:3, 3]
        with torch.autocast(v.device.type, dtype=torch.bfloat16, enabled=bf16):
            sdf = net(v.float()[None], z0.float())
        return float(sdf[0].float().abs().clamp_max(clamp).mean())

    def coarse_blocks(self, P: torch.Tensor, obs: ObjectObservation) -> list[ResidualBlock]:
        """The residual blocks of eq. coarse_loss (``sdf``, ``render``, ``z0_prior``) for the solver; the rays
        are chosen (near / far, free space) at ``P``."""
        cfg, net = self.cfg, self.deepsdf
        dtype = torch.float32
        bf16 = self.f0_autocast == "bf16"

        def sdf(v, z):
            with torch.autocast(v.device.type, dtype=torch.bfloat16, enabled=bf16):
                out = net(v.to(dtype)[None], z.to(dtype))
            return out[0].to(v.dtype)

        n_pts = len(obs.points)
        ws = (cfg.lambda_s / n_pts) ** 0.5

        def r_sdf(P_, z_, x):
            v = P_[:3, :3] @ x + P_[:3, 3]
            return ws * sdf(v[None], z_)

        blocks = [ResidualBlock(r_sdf, obs.points, name="sdf")]
        rays = self._ray_data(P, obs)
        if rays is not None and cfg.lambda_r0 > 0:
            wr = (cfg.lambda_r0 / len(rays)) ** 0.5

            def occ(v, z):
                return self.to_occupancy(sdf(v, z))

            def r_render(P_, z_, ray):
                return wr * self.render_residual(occ, P_, z_, ray)

            blocks.append(ResidualBlock(r_render, rays, name="render"))
        wz = cfg.lambda_z0**0.5
        blocks.append(ResidualBlock(lambda P_, z_, _: wz * z_, None, name="z0_prior"))
        return blocks

    # -------------------------------------------------------------------------------------- dense
    def refine(
        self, P: torch.Tensor, z1: torch.Tensor, features, obs: ObjectObservation, iters: int | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, SolverInfo]:
        """Dense refinement (eq. fine loss) with :math:`F_1` features of the object's TSDF (fixed scale): the
        refined pose, code and the solver's info; a refinement beyond the dense bounds
        (``cfg.dense_max_rotation_deg``, ``cfg.dense_max_translation``; :meth:`local_step`) has diverged and
        returns the start ``P`` and ``z1`` (the info is the solve's)."""
        params = SolverParams(max_iters=iters or self.cfg.dense_iters, rel_tol=self.cfg.rel_tol)
        P_d, z1_d, info = solve(self.refine_blocks(P, features, obs), P, z1.double(), pose_dof=6, params=params)
        if not bool(info.failed) and not self.local_step(P, P_d):
            return P.clone(), z1.double().clone(), info  # diverged: the start stands (dense_max_*)
        return P_d, z1_d, info

    def local_step(self, P_a: torch.Tensor, P_b: torch.Tensor) -> bool:
        """Whether the object poses of camera-to-canonical ``P_a`` and ``P_b`` differ by at most the dense
        bounds (``dense_max_rotation_deg``, ``dense_max_translation`` of the object's size)."""
        cfg = self.cfg
        (T_a, s), (T_b, _) = sim3_to_pose(P_a.double()), sim3_to_pose(P_b.double())
        if not bool(torch.isfinite(T_b).all()):
            return False
        angle = torch.rad2deg(rotation_angle(T_a[:3, :3], T_b[:3, :3], eps=0.0))
        shift = (T_a[:3, 3] - T_b[:3, 3]).norm() / s
        rot_ok = cfg.dense_max_rotation_deg is None or float(angle) <= cfg.dense_max_rotation_deg
        return rot_ok and (cfg.dense_max_translation is None or float(shift) <= cfg.dense_max_translation)

    def refine_blocks(self, P: torch.Tensor, features, obs: ObjectObservation) -> list[ResidualBlock]:
        """The residual blocks of eq. fine loss (``occupancy``, ``render``, ``z1_prior``) for the solver."""
        cfg, net = self.cfg, self.completion
        dtype = torch.float32

        def occ(v, z):
            logits = net.decode(features, v.to(dtype)[None], z.to(dtype)[None])[0]
            return torch.sigmoid(logits).to(v.dtype)

        pts = torch.cat([obs.points, obs.free])
        target = torch.cat([torch.full((len(obs.points),), 0.5), torch.zeros(len(obs.free))]).double().to(pts.device)
        data = torch.cat([pts, target[:, None]], -1)
        wo = (cfg.lambda_o / len(data)) ** 0.5

        def r_occ(P_, z_, datum):
            v = P_[:3, :3] @ datum[:3] + P_[:3, 3]
            return wo * (occ(v[None], z_) - datum[3])

        blocks = [ResidualBlock(r_occ, data, name="occupancy")]
        rays = self._ray_data(P, obs)
        if rays is not None and cfg.lambda_r1 > 0:
            wr = (cfg.lambda_r1 / len(rays)) ** 0.5

            def r_render(P_, z_, ray):
                return wr * self.render_residual(occ, P_, z_, ray)

            blocks.append(ResidualBlock(r_render, rays, name="render"))
        wz = cfg.lambda_z1**0.5
        blocks.append(ResidualBlock(lambda P_, z_, _: wz * z_, None, name="z1_prior"))
        return blocks
