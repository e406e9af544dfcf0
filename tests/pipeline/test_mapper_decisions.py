"""The mapper's decisions on missing evidence, relocalisation by shape, ignored classes and static objects.

Each test steps the mapper (shipped networks) through the first frames of the short demo sequence (three
chairs, chair 1 moving, a person) and then takes the evidence away, or moves an object, and checks what the
mapper decided.
"""

from __future__ import annotations

import math

import pytest
import torch

from objmap.networks.io import default_weights

pytestmark = pytest.mark.skipif(
    not all(default_weights(n).is_file() for n in ("nocs", "deepsdf", "completion")),
    reason="shipped weights not present (objmap/weights/*.pt)",
)


def _mapper(compose_infer, sequence, overrides=(), segmenter=None):
    from objmap.data.tum import TUMSequence
    from objmap.pipeline.mapper import ObjectMapper
    from objmap.pipeline.run import mapper_config
    from objmap.segmentation.gt import GTSegmenter

    # every object confirmed at once (the tests below step two frames, then take the evidence away); the
    # confirmation of new objects has its own test
    confirm = [] if any(o.startswith("mapper.confirm_frames=") for o in overrides) else ["mapper.confirm_frames=1"]
    cfg = compose_infer(sequence, confirm + list(overrides))
    return ObjectMapper(mapper_config(cfg.mapper), segmenter or GTSegmenter()), TUMSequence(sequence)


def _snapshot(mapper):
    return {
        i: (o.T_world_object.clone(), o.z0.clone(), o.z1.clone(), o.n_fused, o.volume.weight.clone())
        for i, o in mapper.objects.items()
    }


def _frames_recorded(mapper, oid):
    return set(mapper.state.objects[oid].trajectory)


def test_an_empty_rendered_model_is_not_evidence(compose_infer, sequence):
    """A refined model that renders no pixel is not an IoU of 1: the object is not tracked that frame (no pose,
    no fusion, codes kept) and lost after ``lost_after`` such frames."""
    mapper, seq = _mapper(compose_infer, sequence, ["mapper.lost_after=2"])
    for i in range(2):
        mapper.step(seq[i])
    ids = sorted(mapper.objects)
    assert ids
    before = _snapshot(mapper)
    render = mapper._render_masks

    def empty_when_verifying(objs, T_wc, K, H, W, poses=None, depth=False):
        out = render(objs, T_wc, K, H, W, poses, depth=depth)
        if poses is None:
            return out
        return (torch.zeros_like(out[0]), out[1]) if depth else torch.zeros_like(out)

    mapper._render_masks = empty_when_verifying
    r = mapper.step(seq[2])
    assert r.untracked and not r.matched, r
    for oid in r.untracked:
        obj = mapper.objects[oid]
        T, z0, z1, n_fused, weight = before[oid]
        assert obj.status == "untracked" and obj.missed == 1
        assert seq[2].index not in _frames_recorded(mapper, oid)
        assert obj.n_fused == n_fused and torch.equal(obj.volume.weight, weight)
        assert torch.equal(obj.z0, z0) and torch.equal(obj.z1, z1)
    r = mapper.step(seq[3])
    assert set(r.lost) == set(ids) - set(r.matched), r
    assert all(mapper.objects[i].status == "lost" for i in r.lost)
    assert sorted(mapper.objects) == ids  # nothing new started from the detections of lost objects


@pytest.mark.parametrize("failure", ["status", "nan"])
def test_a_failed_solve_is_not_evidence(compose_infer, sequence, failure):
    """A dense solve that reports failure (status NON_FINITE) or returns a non-finite pose is not used: the
    object keeps its pose and codes and is not fused."""
    from objmap.optim.solver import SolverStatus

    mapper, seq = _mapper(compose_infer, sequence)
    for i in range(2):
        mapper.step(seq[i])
    before = _snapshot(mapper)
    refine = mapper.estimator.refine

    def failing(P, z1, feats, obs, iters=None):
        P_new, z_new, info = refine(P, z1, feats, obs, iters)
        if failure == "status":
            info.status = torch.tensor(int(SolverStatus.NON_FINITE))
        else:
            P_new = P_new * float("nan")
        return P_new, z_new, info

    mapper.estimator.refine = failing
    r = mapper.step(seq[2])
    assert r.untracked and not r.matched and not r.created, r
    for oid in r.untracked:
        obj = mapper.objects[oid]
        T, z0, z1, n_fused, weight = before[oid]
        assert torch.isfinite(obj.T_world_object).all()
        assert torch.equal(obj.z1, z1) and obj.n_fused == n_fused
        assert seq[2].index not in _frames_recorded(mapper, oid)


@pytest.mark.parametrize("tentative", [False, True])
def test_relocalisation_by_shape_keeps_the_id_far_from_where_it_was(compose_infer, sequence, tentative):
    """A lost object whose last pose is 2 m from where it is seen again (it was carried away while unseen) is
    relocalised by its shape: same id, no new object, back where it is. Not a tentative one (tracked in fewer
    than ``confirm_frames`` frames): the detection starts a new object instead and the tentative one stays
    where it was (in a room, objects started from a small far chair's detection were fitted onto other
    chairs' detections 1.4-1.8 m away)."""
    mapper, seq = _mapper(compose_infer, sequence, ["mapper.confirm_frames=10"] if tentative else [])
    for i in range(3):
        mapper.step(seq[i])
    ids = sorted(mapper.objects)
    obj = max(mapper.objects.values(), key=lambda o: o.n_fused)
    good = obj.T_world_object.clone()
    far = good.clone()
    far[:3, 3] += torch.tensor([1.6, 0.0, 1.2], dtype=torch.float64)  # 2 m away, 2-3 object sizes
    obj.T_world_object, obj.status = far, "lost"
    obj.vanished = True  # (carried away while unseen; the mapper has since seen its old place empty)
    r = mapper.step(seq[3])
    if tentative:
        assert obj.tracked_frames < 10
        assert obj.id not in r.relocalised and len(r.created) == 1, r
        assert torch.equal(obj.T_world_object, far)
        return
    assert obj.id in r.relocalised and not r.created, r
    assert sorted(mapper.objects) == ids
    assert float((obj.T_world_object[:3, 3] - good[:3, 3]).norm()) < 0.06


def test_a_detection_too_small_to_track_from_still_shows_its_object(compose_infer, sequence):
    """A detection under ``min_pixels`` is not used to track its object, but it shows that the object is there:
    the object's place is not "seen empty", so it does not become a relocalisation candidate by shape (in a
    room, a far chair of 120-220 pixels behind a table was marked vanished this way and then fitted onto another
    chair's detection 2.2 m away)."""
    import dataclasses

    import torch.nn.functional as F

    mapper, seq = _mapper(compose_infer, sequence)
    for i in range(3):
        mapper.step(seq[i])
    assert mapper.objects and not any(o.vanished for o in mapper.objects.values())
    segment = mapper.segmenter

    def eroded(frame):  # every detection shrunk by 4 pixels: still on its object, but small
        det = segment(frame)
        keep = -F.max_pool2d(-det.masks[:, None].float(), 9, stride=1, padding=4)[:, 0] > 0.5
        return dataclasses.replace(det, masks=keep)

    frame = seq[3]
    small = eroded(frame.to(mapper.device))
    with_depth = small.masks & torch.isfinite(frame.depth) & (frame.depth > 0)
    n = int(with_depth.flatten(1).sum(1).max())
    assert n > 0
    mapper.cfg = dataclasses.replace(mapper.cfg, min_pixels=n + 1)  # every detection too small to track from
    mapper.segmenter = eroded
    r = mapper.step(frame)
    assert not r.matched and not r.created and not r.relocalised, r
    assert not any(o.vanished for o in mapper.objects.values())


@pytest.mark.parametrize("mobile", [False, True])
def test_a_stationary_object_out_of_view_keeps_its_place(compose_infer, sequence, mobile):
    """Object permanence: an object never seen to move (and whose place was not seen empty) is, while out of view,
    where it was, so the detections that match nothing of the map (its own, and another chair's) start new
    objects instead of taking its id (on the 600-frame run, chairs swapped ids this way); an object seen to
    move (``travelled`` beyond ``duplicate_distance``) may be anywhere, and the same detections relocalise it
    (which shows that its shape fits them: the rule, not the fit, decides)."""
    mapper, seq = _mapper(compose_infer, sequence, ["mapper.static_frames=2"])
    for i in range(3):
        mapper.step(seq[i])
    assert len(mapper.objects) >= 2
    x, y = sorted(mapper.objects.values(), key=lambda o: -o.n_fused)[:2]
    away = x.T_world_object.clone()
    away[:3, 3] += torch.tensor([6.0, 0.0, 0.0], dtype=torch.float64)  # out of view
    x.T_world_object, x.status, x.static = away, "tracked", True
    x.travelled = 3.0 if mobile else 0.0
    x.velocity = torch.eye(4, dtype=torch.float64)
    del mapper.objects[y.id]  # its detection now matches nothing of the map (nor does x's own detection)
    r = mapper.step(seq[3])
    if not mobile:
        assert x.id not in r.relocalised and len(r.created) == 2, r
        assert torch.equal(x.T_world_object, away)
    else:
        assert x.id in r.relocalised and len(r.created) == 1, r
        assert float((x.T_world_object[:3, 3] - away[:3, 3]).norm()) > 1.0


def test_a_static_object_cut_by_the_border_keeps_its_pose(compose_infer, sequence):
    """A static object whose detection touches the image border is not re-solved on the partial view: its
    pose stays, is verified against the detection and the frame is fused there; a detection inside the image
    is solved as usual (``static_solve_every=1``). The motion evidence test is off here: with it, a static object
    cut by the border whose points show motion is solved (the moving chair, static after two frames here;
    ``test_a_static_object_whose_points_show_motion_is_solved_at_once``)."""
    overrides = ["mapper.static_frames=2", "mapper.static_solve_every=1", "mapper.motion_evidence=0"]
    mapper, seq = _mapper(compose_infer, sequence, overrides)
    solves = []
    refine = mapper.estimator.refine

    def counting(*a, **k):
        solves.append(1)
        return refine(*a, **k)

    mapper.estimator.refine = counting
    statics = []
    for i in range(len(seq) - 1):
        mapper.step(seq[i])
        statics = [o for o in mapper.objects.values() if o.static and o.status == "tracked"]
        if statics:
            break
    assert statics, "no object became static"
    before = {o.id: (o.T_world_object.clone(), o.n_fused) for o in statics}
    mapper._at_border = lambda mask: True
    solves.clear()
    r = mapper.step(seq[i + 1])
    kept = [o for o in statics if o.id in r.matched]
    assert kept, r
    for o in kept:
        T, n = before[o.id]
        assert torch.equal(o.T_world_object, T) and o.n_fused == n + 1
    moving = [o for o in mapper.objects.values() if o.id in r.matched and o.id not in before]
    assert len(solves) == len(moving)  # only the objects that were not static were solved


def test_border_test():
    """``_at_border``: a mask with a pixel within ``border_pixels`` of an edge is cut by it."""
    from objmap.pipeline.mapper import MapperConfig, ObjectMapper

    mapper = ObjectMapper.__new__(ObjectMapper)
    mapper.cfg = MapperConfig(border_pixels=2)
    m = torch.zeros(40, 60, dtype=torch.bool)
    m[10:20, 10:20] = True
    assert not mapper._at_border(m)
    for sl in [(slice(38, 39), slice(30, 31)), (slice(5, 6), slice(1, 2)), (slice(0, 1), slice(5, 6)),
               (slice(20, 21), slice(58, 59))]:  # fmt: skip
        e = m.clone()
        e[sl] = True
        assert mapper._at_border(e), sl
    e = m.clone()
    e[2, 2] = True  # 2 pixels in: not within the first 2 rows/columns
    assert not mapper._at_border(e)
    mapper.cfg = MapperConfig(border_pixels=0)
    assert not mapper._at_border(torch.ones(4, 4, dtype=torch.bool))


class _Relabel:
    """The ``gt`` detections with the first chair's detection called a person (the demo's person walks in late)."""

    def __init__(self):
        from objmap.segmentation.gt import GTSegmenter

        self.gt = GTSegmenter()

    def __call__(self, frame):
        import dataclasses

        det = self.gt(frame)
        classes = list(det.classes)
        if "chair" in classes:
            classes[classes.index("chair")] = "person"
        return dataclasses.replace(det, classes=classes)


def test_ignored_classes_are_never_objects_and_are_kept_out_of_camera_tracking(compose_infer, sequence):
    """``ignored_classes`` wins over ``mapped_classes`` (no person becomes an object) and its pixels are kept
    out of camera tracking; a class neither mapped nor ignored is part of the background."""
    mapper, seq = _mapper(compose_infer, sequence, ["mapper.mapped_classes=[chair,person]"], _Relabel())
    for i in range(2):
        mapper.step(seq[i])
        det = mapper.last_detections
        person = det.masks[det.classes.index("person")]
        assert bool(mapper.last_exclude[person].all())
    assert mapper.objects and all(o.cls == "chair" for o in mapper.objects.values())

    plain, _ = _mapper(compose_infer, sequence, ["mapper.ignored_classes=[]"], _Relabel())
    plain.step(seq[0])
    det = plain.last_detections
    person = det.masks[det.classes.index("person")]
    assert not bool(plain.last_exclude[person].any())  # neither mapped nor ignored: background
    chairs = [det.masks[j] for j, c in enumerate(det.classes) if c == "chair"]
    assert chairs and all(bool(plain.last_exclude[c].all()) for c in chairs)  # not yet static: excluded


def test_static_objects_join_camera_tracking(compose_infer, sequence):
    """Once an object's pose has held still for ``static_frames`` frames its detection is tracked against as
    background; people and the other chairs' detections stay excluded."""
    from objmap.tracking.association import mask_iou

    mapper, seq = _mapper(compose_infer, sequence, ["mapper.static_frames=2"])
    statics = set()
    for i in range(len(seq)):
        r = mapper.step(seq[i])
        statics |= set(r.static)
        if not r.static:
            continue
        det, ex = mapper.last_detections, mapper.last_exclude
        for j, c in enumerate(det.classes):
            m = det.masks[j]
            if c == "person":
                assert bool(ex[m].all())
        # each static object's detection (the one its model overlaps most) is used where its model explains it
        for oid in r.static:
            obj = mapper.objects[oid]
            model = mapper._render_masks([obj], r.T_world_camera, seq[i].K, *seq[i].depth.shape)[0]
            chairs = [j for j, c in enumerate(det.classes) if c == "chair"]
            iou = mask_iou(det.masks[chairs], model[None])[:, 0]
            j = chairs[int(iou.argmax())]
            assert float(iou.max()) > 0.15
            used = det.masks[j] & ~ex
            assert int(used.sum()) > 0.5 * int((det.masks[j] & model).sum()), (i, oid)
        assert float(mapper.camera.last_info.n_valid) > 0
    assert statics, "no object became static in the sequence"


def test_static_test_thresholds():
    """An object is static when its last ``static_frames`` poses stay within the translation and rotation
    thresholds of the newest (jitter of 5 mm and 1 degree: static; a 3 cm drift: not; too few: not)."""
    from objmap.geometry.lie import se3_exp
    from objmap.pipeline.mapper import MappedObject, MapperConfig, ObjectMapper

    cfg = MapperConfig(static_frames=4, static_translation=0.02, static_rotation_deg=3.0)
    mapper = ObjectMapper.__new__(ObjectMapper)
    mapper.cfg = cfg
    g = torch.Generator().manual_seed(0)

    def run(steps):
        obj = MappedObject(1, "chair", 1.0, torch.eye(4, dtype=torch.float64), torch.zeros(1), torch.zeros(1), None)
        out = []
        for xi in steps:
            obj.T_world_object = se3_exp(xi)
            mapper._update_static(obj)
            out.append(obj.static)
        return out

    deg = math.pi / 180
    noise = [(torch.rand(6, generator=g, dtype=torch.float64) - 0.5) for _ in range(6)]
    jitter = [torch.cat([n[:3] * 0.005, n[3:] * deg]) for n in noise]
    assert run(jitter) == [False, False, False, True, True, True]
    drift = [torch.tensor([0.01 * k, 0, 0, 0, 0, 0], dtype=torch.float64) for k in range(6)]
    assert run(drift) == [False] * 6  # 3 cm over 4 frames
    turn = [torch.tensor([0, 0, 0, 0, 1.5 * k * deg, 0], dtype=torch.float64) for k in range(6)]
    assert run(turn) == [False] * 6  # 4.5 degrees over 4 frames


def test_static_motion_test_averages_noise_and_takes_motion():
    """A static object's solves within the static thresholds are noise: its pose becomes their mean (closer to
    the truth than one solve: 5 mm jitter averaged over 10 solves); one solve 10 cm away is suspect (the pose
    held), and motion when the next solve agrees (``motion_confirm=2``): then taken as it is; a suspect solve
    followed by one back in place moves nothing; with ``motion_confirm=1`` one solve moves it; a non-static
    object takes every solve as it is."""
    from objmap.geometry.lie import se3_exp
    from objmap.pipeline.mapper import MappedObject, MapperConfig, ObjectMapper

    mapper = ObjectMapper.__new__(ObjectMapper)
    mapper.cfg = MapperConfig(static_average=10, static_translation=0.03, static_rotation_deg=5.0)
    g = torch.Generator().manual_seed(1)
    truth = se3_exp(torch.tensor([0.5, 0.0, 2.0, 0.0, 0.3, 0.0], dtype=torch.float64))
    obj = MappedObject(1, "chair", 1.0, truth.clone(), torch.zeros(1), torch.zeros(1), None, static=True)

    def noisy(sigma_t=0.005, sigma_r=math.pi / 180):
        n = torch.randn(6, generator=g, dtype=torch.float64)
        return truth @ se3_exp(torch.cat([n[:3] * sigma_t, n[3:] * sigma_r]))

    single, averaged = [], []
    for _ in range(30):
        T = noisy()
        out, suspect = mapper._static_motion_test(obj, T)
        assert not suspect
        obj.T_world_object = out
        single.append(float((T[:3, 3] - truth[:3, 3]).norm()))
        averaged.append(float((out[:3, 3] - truth[:3, 3]).norm()))
    assert len(obj.solves) == 10
    assert sum(averaged[10:]) < 0.6 * sum(single[10:])
    R = obj.T_world_object[:3, :3]
    assert torch.allclose(R.T @ R, torch.eye(3, dtype=torch.float64), atol=1e-9) and float(torch.det(R)) > 0
    moved = truth.clone()
    moved[:3, 3] += torch.tensor([0.1, 0.0, 0.0], dtype=torch.float64)
    held = obj.T_world_object.clone()
    out, suspect = mapper._static_motion_test(obj, moved)
    assert suspect and torch.equal(out, held) and len(obj.solves) == 10  # one solve: suspect, the pose held
    back, suspect = mapper._static_motion_test(obj, noisy())
    assert not suspect and not obj.suspect and float((back[:3, 3] - held[:3, 3]).norm()) < 0.01
    obj.T_world_object = back
    assert mapper._static_motion_test(obj, moved)[1]
    again = moved.clone()
    again[:3, 3] += torch.tensor([0.0, 0.005, 0.0], dtype=torch.float64)  # the next solve agrees: motion
    out, suspect = mapper._static_motion_test(obj, again)
    assert not suspect and torch.equal(out, again) and not obj.solves and not obj.suspect
    obj.T_world_object = truth.clone()
    mapper.cfg = MapperConfig(static_average=10, static_translation=0.03, static_rotation_deg=5.0, motion_confirm=1)
    assert torch.equal(mapper._static_motion_test(obj, moved)[0], moved)
    obj.static = False
    T = noisy()
    assert mapper._static_motion_test(obj, T) == (T, False)


def test_seen_empty():
    """A place is seen empty when the model rendered there covers at least ``min_pixels`` pixels, under 10% of
    them under a mapped detection and under half under any other (a person in front of it)."""
    from objmap.pipeline.mapper import MapperConfig, ObjectMapper

    mapper = ObjectMapper.__new__(ObjectMapper)
    mapper.cfg = MapperConfig(min_pixels=100)
    H, W = 60, 80
    rendered = torch.zeros(H, W, dtype=torch.bool)
    rendered[10:30, 10:30] = True  # 400 pixels
    none = torch.zeros(H, W, dtype=torch.bool)
    assert mapper._seen_empty(rendered, none, none)
    det = none.clone()
    det[10:30, 10:16] = True  # 30% under a chair detection: the chair may be there, not evidence of absence
    assert not mapper._seen_empty(rendered, det, none)
    det = none.clone()
    det[10:30, 10:12] = True  # 10%
    assert not mapper._seen_empty(rendered, det, none)
    det[10:30, 10:11] = False  # 5%
    assert mapper._seen_empty(rendered, det, none)
    person = none.clone()
    person[10:30, 10:22] = True  # 60% hidden by a person: not seen
    assert not mapper._seen_empty(rendered, none, person)
    small = none.clone()
    small[0:5, 0:5] = True  # 25 pixels < min_pixels: too little seen to say
    assert not mapper._seen_empty(small, none, none)


def test_mostly_hidden():
    """A detection covering less than ``min_visible`` of the fraction of its model's projection that the
    object's recent detections covered is mostly hidden; an object always seen in part is not."""
    from objmap.pipeline.mapper import MappedObject, MapperConfig, ObjectMapper

    mapper = ObjectMapper.__new__(ObjectMapper)
    mapper.cfg = MapperConfig(min_visible=0.5)
    obj = MappedObject.__new__(MappedObject)
    obj.seen = __import__("collections").deque(maxlen=10)
    model = torch.zeros(40, 60, dtype=torch.bool)
    model[10:30, 10:30] = True  # 400 pixels

    def det(cols):
        d = torch.zeros_like(model)
        d[10:30, 10 : 10 + cols] = True
        return d

    assert not mapper._mostly_hidden(obj, det(9), model)  # 45%: its first view, the reference
    assert not mapper._mostly_hidden(obj, det(8), model)  # 40%: always half behind a table, still solved
    assert list(obj.seen) == [0.45, 0.4]
    assert mapper._mostly_hidden(obj, det(4), model)  # 20% < half of 45%: a person passes in front
    assert list(obj.seen) == [0.45, 0.4]  # a hidden view is no reference
    assert not mapper._mostly_hidden(obj, det(20), model) and mapper._mostly_hidden(obj, det(9), model)
    assert not mapper._mostly_hidden(obj, det(4), torch.zeros_like(model))  # no projection: nothing to compare
    mapper.cfg = MapperConfig(min_visible=0.0)
    assert not mapper._mostly_hidden(obj, det(0), model)


def test_partial_detection_goes_to_the_object_it_lies_in():
    """A detection IoU left unmatched that lies by ``partial_containment`` inside one unmatched object's
    projection of its class is associated with it; the most contained wins; other classes, matched objects
    and detections that stick out stay apart."""
    from types import SimpleNamespace

    from objmap.pipeline.mapper import MapperConfig, ObjectMapper
    from objmap.tracking.association import Association

    mapper = ObjectMapper.__new__(ObjectMapper)
    mapper.cfg = MapperConfig(partial_containment=0.8)
    mapper.frame_count = 0
    H, W = 40, 80
    models = torch.zeros(3, H, W, dtype=torch.bool)
    models[0, 5:35, 5:25] = True  # object A (unmatched)
    models[1, 5:35, 30:50] = True  # object B (matched to detection 0)
    models[2, 5:35, 55:75] = True  # object C, a table: another class
    dets = torch.zeros(4, H, W, dtype=torch.bool)
    dets[0, 5:35, 30:50] = True  # B's own detection
    dets[1, 25:35, 6:14] = True  # the legs of A below a table: all inside A
    dets[2, 25:35, 40:49] = True  # inside B, which is taken
    dets[3, 5:15, 56:70] = True  # inside C, of another class
    visible = [
        SimpleNamespace(id=1, cls="chair"),
        SimpleNamespace(id=2, cls="chair"),
        SimpleNamespace(id=3, cls="table"),
    ]
    assoc = Association([(0, 1)], [1, 2, 3], [0, 2])
    out = mapper._associate_partial(assoc, dets, ["chair"] * 4, models, visible)
    assert out.matches == [(0, 1), (1, 0)] and out.unmatched_dets == [2, 3] and out.unmatched_models == [2]
    stick_out = dets.clone()
    stick_out[1, 25:35, 0:14] = True  # 30% outside A: a detection of something else
    out = mapper._associate_partial(assoc, stick_out, ["chair"] * 4, models, visible)
    assert out.matches == [(0, 1)]
    mapper.cfg = MapperConfig(partial_containment=1.0)
    assert mapper._associate_partial(assoc, dets, ["chair"] * 4, models, visible) == assoc


def test_border_cut_detection_starts_an_object_only_when_it_persists():
    """An unexplained detection cut by the image border starts an object only once cut detections of its class
    have been estimated at the same place (within ``duplicate_distance`` scales) in ``border_start_frames``
    frames in a row: a gap, another place or another class starts the count again; 0 never starts one."""
    from objmap.pipeline.mapper import MapperConfig, ObjectMapper

    mapper = ObjectMapper.__new__(ObjectMapper)
    mapper.cfg = MapperConfig(border_start_frames=4, duplicate_distance=0.5)
    mapper._border_pending = []

    def pose(x):
        T = torch.eye(4, dtype=torch.float64)
        T[0, 3] = x
        return T

    def frames(xs, cls="chair", start=0):
        out = []
        for k, x in enumerate(xs):
            mapper.frame_count = start + k
            out.append(mapper._border_persists(cls, pose(x), 1.0) if x is not None else False)
        return out

    assert frames([0.0, 0.02, 0.04, 0.06]) == [False, False, False, True]  # moving slowly: one run
    assert frames([0.0, 0.0, None, 0.0, 0.0, 0.0, 0.0], start=10) == [False] * 6 + [True]  # a gap restarts it
    assert frames([0.0, 2.0, 0.0, 2.0, 0.0, 2.0], start=30) == [False] * 6  # jumping between places: no run
    mapper.frame_count = 40
    assert not mapper._border_persists("table", pose(0.0), 1.0)
    assert frames([0.0, 0.0, 0.0, 0.0], start=41) == [False, False, False, True]  # the table's run is not the chair's
    mapper.cfg = MapperConfig(border_start_frames=0)
    assert frames([0.0] * 12, start=50) == [False] * 12
    with pytest.raises(ValueError, match="mapper.border_start_frames"):
        MapperConfig(border_start_frames=-1)


def test_a_new_object_is_tentative_until_confirmed(compose_infer, sequence):
    """A new object not tracked in the frame after it was started is removed from the map and from the outputs
    (a one-frame object); one tracked in ``confirm_frames`` frames in a row stays, and a later failure only
    leaves it untracked."""
    from objmap.pipeline.mapper import Tracked

    mapper, seq = _mapper(compose_infer, sequence, ["mapper.confirm_frames=3"])
    r = mapper.step(seq[0])
    ids = sorted(r.created)
    assert len(ids) >= 2 and all(mapper.tentative(mapper.objects[i]) for i in ids)
    ghost = ids[0]
    track = mapper._track_object

    def fails_for_ghost(obj, *args, **kwargs):
        if obj.id == ghost:
            return Tracked(False, "test: no usable estimate", True)
        return track(obj, *args, **kwargs)

    mapper._track_object = fails_for_ghost
    r = mapper.step(seq[1])
    assert ghost not in mapper.objects and ghost not in mapper.state.objects
    assert ghost not in r.created  # its detection is not made a new object in the frame it failed
    kept = [i for i in ids if i != ghost]
    assert all(i in mapper.objects for i in kept)
    mapper._track_object = track
    mapper.step(seq[2])
    confirmed = [i for i in kept if i in mapper.objects and not mapper.tentative(mapper.objects[i])]
    assert confirmed, "objects tracked in three frames in a row are confirmed"
    victim = confirmed[0]

    def fails_for_victim(obj, *args, **kwargs):
        return Tracked(False, "test", True) if obj.id == victim else track(obj, *args, **kwargs)

    mapper._track_object = fails_for_victim
    r = mapper.step(seq[3])
    assert victim in mapper.objects and victim in r.untracked  # confirmed: a failure does not remove it


def test_a_turned_prediction_is_caught_by_the_single_frame_estimate(compose_infer, sequence):
    """Every object's prediction turned by 70 degrees about its up axis before frame 2: with ``nocs_restart`` the
    coarse solve of an object that has moved starts from F_n + Umeyama's pose of the frame where F0 fits the
    points better there, and the poses end near those of an undisturbed run; without it, or for objects that
    have not moved from where they were first seen, the turn stays in the poses (partly: the solves alone undo
    most of it, all of a 40-degree turn with the 64³ F1 of the default profile, hence 70)."""
    import numpy as np

    from objmap.geometry.lie import so3_exp
    from objmap.metrics.trajectory import rotation_angle_deg

    def run(turn: bool, restart: bool, moved: bool = True):
        # the motion evidence test against the fused surface (reference_surface) also undoes the turn (the points
        # show no motion since the reference pose, so that pose is kept): off, to see the restart alone
        over = [f"mapper.nocs_restart={str(restart).lower()}", "mapper.reference_surface=false"]
        mapper, seq = _mapper(compose_infer, sequence, over)
        for i in range(2):
            mapper.step(seq[i])
        if turn:
            R = torch.eye(4, dtype=torch.float64)
            R[:3, :3] = so3_exp(torch.tensor([0.0, math.radians(70.0), 0.0], dtype=torch.float64))
            for o in mapper.objects.values():
                assert not o.static  # the restart is for moving (not yet static) objects
                o.T_world_object = o.T_world_object @ R
                # moved: tracked beyond static_translation from its first pose (else: not moved at all)
                o.travelled = 2 * mapper.cfg.static_translation if moved else 0.0
        mapper.step(seq[2])
        return {i: o.T_world_object.clone() for i, o in mapper.objects.items()}

    def error(poses, ref):  # mean rotation angle (degrees) between the objects' poses and the reference's
        return float(np.mean([rotation_angle_deg((poses[i][:3, :3].T @ ref[i][:3, :3]).numpy()) for i in ref]))

    ref = run(False, True)
    restarted, held, unmoved = run(True, True), run(True, False), run(True, True, moved=False)
    assert set(restarted) == set(ref) == set(held) == set(unmoved)
    assert error(restarted, ref) < 10.0  # degrees, mean over the objects
    assert error(held, ref) > 2 * error(restarted, ref)
    assert error(unmoved, ref) > 2 * error(restarted, ref)  # never restarted: the turn stays


def test_the_final_mesh_is_decoded_with_mesh_code(compose_infer, sequence):
    """``mesh_code=prior``: the meshes of the run (masks, verification) use the fitted code z1, so the poses are
    those of ``mesh_code=fitted``; the final completed mesh is F1's at z1 = 0, whatever z1 the refinement fitted."""
    import numpy as np

    runs = {}
    for code in ("fitted", "prior"):  # F1's own meshes (mesh_fused_weight=0: the fused surface not kept)
        mapper, seq = _mapper(compose_infer, sequence, [f"mapper.mesh_code={code}", "mapper.mesh_fused_weight=0"])
        for i in range(2):
            mapper.step(seq[i])
        runs[code] = mapper
    fitted, prior = runs["fitted"], runs["prior"]
    assert set(fitted.objects) == set(prior.objects)
    for i, o in prior.objects.items():
        assert torch.equal(o.T_world_object, fitted.objects[i].T_world_object)
    oid = next(iter(prior.objects))
    obj = prior.objects[oid]
    gen = torch.Generator().manual_seed(0)
    obj.z1 = 3.0 * torch.randn(obj.z1.shape, generator=gen, dtype=obj.z1.dtype)  # a code far from the prior's
    run_mesh = prior.completed_mesh(oid, "fitted")
    prior.finish()
    final = obj.mesh_completed
    z1, obj.z1 = obj.z1, torch.zeros_like(obj.z1)
    res = prior.cfg.final_mesh_resolution
    at_zero = prior.completed_mesh(oid, "fitted", resolution=res)  # the fitted code, set to zero by hand
    obj.z1 = z1
    assert np.array_equal(final.vertices, at_zero.vertices) and np.array_equal(final.faces, at_zero.faces)
    assert not (len(run_mesh.vertices) == len(final.vertices) and np.allclose(run_mesh.vertices, final.vertices))
    # the final mesh's finer grid (final_mesh_resolution, above the run's mesh_resolution) lies nearer the
    # decoded field's zero level: F1's logits at its vertices are smaller than at the run-resolution mesh's
    assert res > prior.cfg.mesh_resolution
    coarse = prior.completed_mesh(oid, "prior")
    field = prior._completed_logits(obj, "prior")

    def off_level(mesh):
        return field(torch.as_tensor(mesh.vertices, dtype=torch.float32)).abs().mean().item()

    assert off_level(final) < 0.8 * off_level(coarse)


def test_objects_move_only_where_their_points_show_motion(compose_infer, sequence):
    """The motion evidence test in the mapper (on by default): the static chairs keep the pose of their last
    taken solve in every later frame (with the test off, the solves move them), while the moving chair is not
    held: from the second frame to the last it moves by its ground-truth motion within half of it (its pose
    lags by the frames it takes the motion since its reference view to exceed the least motion)."""

    def run(overrides):
        mapper, seq = _mapper(compose_infer, sequence, overrides)
        poses: dict[int, list[torch.Tensor]] = {}
        for i in range(len(seq)):
            mapper.step(seq[i])
            for oid, o in mapper.objects.items():
                poses.setdefault(oid, []).append(o.T_world_object.clone())
        return mapper, seq, poses

    mapper, seq, poses = run([])
    assert mapper.cfg.motion_evidence > 0  # the default
    C0 = seq.gt_poses[0].double()
    # the mapper's world is its first camera; the ground truth's is C0's
    gt = {g: torch.linalg.inv(C0) @ o.T_world_object.double() for g, o in seq.objects.items() if o.cls == "chair"}
    moving = {g for g, T in gt.items() if float((T[-1, :3, 3] - T[0, :3, 3]).norm()) > 0.01}
    assert len(moving) == 1 and len(gt) == 3 and len(poses) == 3, (moving, list(gt), list(poses))

    def nearest(T):  # the ground-truth chair nearest a mapped pose at the last frame
        return min(gt, key=lambda g: float((gt[g][len(seq) - 1, :3, 3] - T[:3, 3]).norm()))

    for oid, Ts in poses.items():
        g = nearest(Ts[-1])
        if g in moving:
            est = float((Ts[-1][:3, 3] - Ts[1][:3, 3]).norm())
            true = float((gt[g][len(seq) - 1, :3, 3] - gt[g][1, :3, 3]).norm())
            assert abs(est - true) < 0.5 * true, (oid, est, true)
        else:
            assert all(torch.equal(T, Ts[1]) for T in Ts[2:]), oid  # held at its frame-1 pose
            # held frames count towards the static test: static after static_frames tracked frames
            assert mapper.objects[oid].static, oid

    _, _, off = run(["mapper.motion_evidence=0"])
    static_ids = [oid for oid, Ts in poses.items() if nearest(Ts[-1]) not in moving]
    assert any(not torch.equal(T, off[oid][1]) for oid in static_ids for T in off[oid][2:])


def test_a_static_object_whose_points_show_motion_is_solved_at_once(compose_infer, sequence):
    """Between its solves (``static_solve_every``) a static object keeps its pose without a solve, unless its
    points show motion since its reference view: then it is solved in that frame and moves. Every chair is
    made static after two frames; three frames later (the moving chair's points 3-5 cm from its reference
    view) only the moving chair is solved, and it moves by its ground-truth motion within half of it."""
    from collections import deque

    mapper, seq = _mapper(compose_infer, sequence, ["mapper.static_solve_every=100"])
    for i in range(2):
        mapper.step(seq[i])
    C0 = seq.gt_poses[0].double()
    gt = {g: torch.linalg.inv(C0) @ o.T_world_object.double() for g, o in seq.objects.items() if o.cls == "chair"}
    moving = [g for g, T in gt.items() if float((T[-1, :3, 3] - T[0, :3, 3]).norm()) > 0.01]
    assert len(moving) == 1 and len(mapper.objects) == 3
    g = moving[0]
    mover = min(mapper.objects.values(), key=lambda o: float((gt[g][1, :3, 3] - o.T_world_object[:3, 3]).norm()))
    before = {}
    for o in mapper.objects.values():
        assert o.reference is not None and torch.equal(o.reference.T_world_object, o.T_world_object)
        o.history = deque([o.T_world_object.clone()] * mapper.cfg.static_frames)
        o.static, o.velocity = True, torch.eye(4, dtype=o.velocity.dtype)  # as the static test leaves it
        before[o.id] = (o.T_world_object.clone(), o.last_solve)
    r = mapper.step(seq[4])
    assert sorted(r.matched) == sorted(mapper.objects), r
    for o in mapper.objects.values():
        T, last_solve = before[o.id]
        if o is mover:
            assert o.last_solve > last_solve, "the moving chair was not solved"
            est = float((o.T_world_object[:3, 3] - T[:3, 3]).norm())
            true = float((gt[g][4, :3, 3] - gt[g][1, :3, 3]).norm())
            assert abs(est - true) < 0.5 * true, (est, true)
        else:
            assert o.last_solve == last_solve and torch.equal(o.T_world_object, T), o.id


def test_a_moving_object_follows_its_points_not_a_biased_solve(compose_infer, sequence):
    """Where the points show motion, the pose is the reference pose moved by their rigid alignment, pulled
    ``motion_solve_weight`` towards the solve's: with weight 0, dense solves biased by 3 cm (camera x) from
    the third frame on leave the moving chair's last pose within 1 cm of the unbiased run's; with weight 1
    (the solve's pose) the same bias moves it by more than 2 cm."""
    from objmap.tracking.objects import pose_to_sim3, sim3_to_pose

    def run(weight, bias):
        # one start for new objects: this test isolates the blend. With the default four yaw starts the weight-0
        # biased run ends 1.4 cm from its unbiased one (weight 1: 4.2 cm), not yet explained (session 17)
        # profile=clean64: the blend, not the F1, is under test (with session 33's default F1 the weight-0 run
        # ends 1.0013 cm from its unbiased one, the weight-1 run 5.1 cm)
        overrides = [f"mapper.motion_solve_weight={weight}", "mapper.start_yaws=1", "profile=clean64"]
        mapper, seq = _mapper(compose_infer, sequence, overrides)
        refine = mapper.estimator.refine

        def biased(*a, **k):
            P, z1, info = refine(*a, **k)
            if bias and mapper.frame_count >= 2:
                T, s = sim3_to_pose(P)
                T = T.clone()
                T[0, 3] += 0.03
                P = pose_to_sim3(T, s)
            return P, z1, info

        mapper.estimator.refine = biased
        for i in range(len(seq)):
            mapper.step(seq[i])
        return mapper, seq

    mapper, seq = run(0.0, False)
    C0 = seq.gt_poses[0].double()
    gt = {g: torch.linalg.inv(C0) @ o.T_world_object.double() for g, o in seq.objects.items() if o.cls == "chair"}
    g = next(g for g, T in gt.items() if float((T[-1, :3, 3] - T[0, :3, 3]).norm()) > 0.01)
    last = len(seq) - 1

    def mover(m):
        return min(m.objects.values(), key=lambda o: float((gt[g][last, :3, 3] - o.T_world_object[:3, 3]).norm()))

    ref = mover(mapper).T_world_object[:3, 3]
    follows = float((mover(run(0.0, True)[0]).T_world_object[:3, 3] - ref).norm())
    solve = float((mover(run(1.0, True)[0]).T_world_object[:3, 3] - ref).norm())
    assert follows < 0.01 < 0.02 < solve, (follows, solve)


def test_a_start_turned_from_f_n_is_caught_by_the_yaw_starts(compose_infer, sequence):
    """``start_yaws``: F_n's pose turned by 180 degrees about the up axis (a chair's front taken for its back)
    starts the new objects turned with one start (the coarse solve does not turn them back); with four starts
    the solve from the turned-back start ends at the lower cost, and every object starts within 20 degrees of
    where it starts from F_n's own pose."""
    from objmap.geometry.lie import so3_log
    from objmap.pipeline.mapper import _yaw

    def first_poses(overrides, turn):
        mapper, seq = _mapper(compose_infer, sequence, overrides)
        init = mapper.estimator.initialise

        def turned(*a, **k):
            P = init(*a, **k)
            return _yaw(math.pi, P) @ P if turn else P

        mapper.estimator.initialise = turned
        mapper.step(seq[0])
        return {oid: o.T_world_object.clone() for oid, o in mapper.objects.items()}

    def angle_deg(Ta, Tb):
        return math.degrees(float(so3_log((Ta[:3, :3].T @ Tb[:3, :3]).cpu()).norm()))

    ref = first_poses(["mapper.start_yaws=1"], turn=False)
    one = first_poses(["mapper.start_yaws=1"], turn=True)
    four = first_poses(["mapper.start_yaws=4"], turn=True)
    assert len(ref) == len(one) == len(four) == 3

    def nearest(poses, T):
        return min(poses.values(), key=lambda P: float((P[:3, 3] - T[:3, 3]).norm()))

    assert all(angle_deg(nearest(one, T), T) > 120 for T in ref.values())
    assert all(angle_deg(nearest(four, T), T) < 20 for T in ref.values())


def test_a_new_object_settles_on_its_first_frame(compose_infer, sequence):
    """``settle_new``: a new object's first frame is solved again (coarse, then dense against the volume just
    fused) and becomes its reference view, so a static chair keeps that pose at the next frame (its points show
    no motion); without it the next frame's solve is taken and moves every static chair (by 3-7 mm here)."""

    def first_two(settle):
        mapper, seq = _mapper(compose_infer, sequence, [f"mapper.settle_new={settle}"])
        poses: dict[int, list[torch.Tensor]] = {}
        for i in range(2):
            mapper.step(seq[i])
            for oid, o in mapper.objects.items():
                poses.setdefault(oid, []).append(o.T_world_object.clone())
        return mapper, seq, poses

    mapper, seq, on = first_two("true")
    C0 = seq.gt_poses[0].double()
    gt = {g: torch.linalg.inv(C0) @ o.T_world_object.double() for g, o in seq.objects.items() if o.cls == "chair"}
    still = [T[0] for T in gt.values() if float((T[-1, :3, 3] - T[0, :3, 3]).norm()) < 0.01]
    assert len(still) == 2 and len(on) == 3

    def static_ids(poses):
        return [min(poses, key=lambda i: float((poses[i][0][:3, 3] - T[:3, 3]).norm())) for T in still]

    for oid in static_ids(on):
        assert mapper.objects[oid].reference is not None
        assert torch.equal(on[oid][1], on[oid][0]), oid
    _, _, off = first_two("false")
    steps = [float((off[oid][1][:3, 3] - off[oid][0][:3, 3]).norm()) for oid in static_ids(off)]
    assert all(s > 1e-3 for s in steps), steps


@pytest.mark.parametrize("seed,quarter_turns", [(100001, 0), (100001, 2), (100004, 1)])
def test_a_static_object_is_turned_to_where_its_fused_surface_fits_the_prior(compose_infer, sequence, seed,
                                                                             quarter_turns):  # fmt: skip
    """A static object whose canonical frame is a procedural chair turned by k quarter turns about up (its
    volume filled from the chair's exact SDF, turned) is turned back at the end: its volume then holds the
    unturned chair (to round-off), its trajectory's rotations are turned by the inverse and its positions kept.
    Unturned (k = 0), nothing changes."""
    from objmap.fusion import voxel_centers
    from objmap.pipeline.mapper import _yaw
    from objmap.pipeline.objects import MappedObject
    from objmap.pipeline.outputs import ObjectRecord
    from objmap.world.shapes import make_chair

    mapper, _ = _mapper(compose_infer, sequence)
    chair = make_chair(seed)

    def filled(k):
        vol = mapper._new_volume()
        a = voxel_centers(vol.resolution, vol.size, dtype=torch.float64)
        c = torch.stack(torch.meshgrid(a, a, a, indexing="ij"), -1).reshape(-1, 3)
        R = _yaw(math.pi / 2 * k, torch.eye(4, dtype=torch.float64))[:3, :3]
        sdf = chair.sdf(c @ R)  # the chair turned by R: the value at p is the SDF at R^-1 p
        vol.tsdf.copy_((sdf / vol.truncation).clamp(-1, 1).reshape(vol.tsdf.shape).to(vol.tsdf))
        vol.weight.fill_(1.0)
        return vol

    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = _yaw(0.4, T)[:3, :3]
    T[:3, 3] = torch.tensor([0.5, -0.2, 2.0], dtype=torch.float64)
    z0 = torch.zeros(mapper.estimator.z0_dim, dtype=torch.float64)
    z1 = torch.zeros(mapper.estimator.z1_dim, dtype=torch.float64)
    obj = MappedObject(1, "chair", 0.9, T.clone(), z0, z1, filled(quarter_turns), static=True)
    mapper.objects[1] = obj
    rec = mapper.state.add_object(ObjectRecord(1, "chair", 0.9))
    rec.add_pose(0, 0.0, T)
    rec.add_pose(1, 0.1, T)
    before = obj.volume.tsdf.clone()
    turned = mapper._reorient(obj)
    assert turned == (quarter_turns != 0)
    if not turned:
        assert torch.equal(obj.volume.tsdf, before) and torch.equal(obj.T_world_object, T)
        return
    torch.testing.assert_close(obj.volume.tsdf, filled(0).tsdf, atol=1e-5, rtol=0)
    R = _yaw(math.pi / 2 * quarter_turns, T)  # the turn that the volume undid
    for pose in (obj.T_world_object, *(torch.from_numpy(p) for _, p in rec.trajectory.values())):
        torch.testing.assert_close(pose[:3, 3], T[:3, 3], atol=1e-12, rtol=0)
        torch.testing.assert_close(pose[:3, :3], T[:3, :3] @ R[:3, :3], atol=1e-9, rtol=0)


def test_shows_small_part():
    """A detection with fewer pixels than ``min_visible`` times the fraction of its model's projection that the
    object's detections covered lately, times that projection, shows only a part of it, wherever it lies; one of
    its usual size does not; without a record of its views or a projection, or with ``min_visible`` 0, nothing
    is decided."""
    from collections import deque

    from objmap.pipeline.mapper import MappedObject, MapperConfig
    from objmap.pipeline.objects import shows_small_part

    cfg = MapperConfig(min_visible=0.5)
    obj = MappedObject.__new__(MappedObject)
    obj.seen = deque([0.3, 0.6], maxlen=10)
    model = torch.zeros(40, 60, dtype=torch.bool)
    model[10:30, 10:30] = True  # 400 pixels: a part is under 0.5 * 0.6 * 400 = 120 of them

    def det(rows, c0):
        d = torch.zeros_like(model)
        d[10 : 10 + rows, c0 : c0 + 10] = True
        return d

    assert shows_small_part(obj, det(11, 10), model, cfg)  # 110 pixels inside the projection
    assert shows_small_part(obj, det(11, 40), model, cfg)  # ... or beside it (legs its model lacks)
    assert not shows_small_part(obj, det(12, 40), model, cfg)  # 120: the chair itself, moved aside
    assert list(obj.seen) == [0.3, 0.6]  # records nothing
    assert not shows_small_part(obj, det(11, 10), torch.zeros_like(model), cfg)
    assert not shows_small_part(obj, det(11, 10), model, MapperConfig(min_visible=0.0))
    obj.seen.clear()
    assert not shows_small_part(obj, det(11, 10), model, cfg)


def _static_with_detection(mapper, seq, frames, still=False):
    """Step ``mapper`` until an object is static and tracked (with ``still``, one on a chair that does not
    move in the ground truth); returns it, the next frame's index and that frame's
    detection of it (the ground-truth instance whose mask its model, at the last camera pose, covers most),
    with the object's model mask there."""
    C0 = seq.gt_poses[0].double()
    gt = [torch.linalg.inv(C0) @ o.T_world_object.double() for o in seq.objects.values() if o.cls == "chair"]
    moving = [T[:, :3, 3] for T in gt if float((T[-1, :3, 3] - T[0, :3, 3]).norm()) > 0.01]

    def on_a_still_chair(o):  # farther than 30 cm from every moving chair, from start to end
        c = o.T_world_object[:3, 3].cpu().double()
        return all(float((m - c).norm(dim=1).min()) > 0.3 for m in moving)

    statics, i = [], 0
    for i in range(frames):
        mapper.step(seq[i])
        statics = [o for o in mapper.objects.values() if o.static and o.status == "tracked"]
        if still:
            statics = [o for o in statics if on_a_still_chair(o)]
        if statics:
            break
    assert statics, "no object became static"
    obj = max(statics, key=lambda o: o.n_fused)
    frame = seq[i + 1].to(mapper.device)
    _, _, T_cam = mapper.state.camera_poses()
    T_wc = torch.as_tensor(T_cam[-1], dtype=torch.float64, device=mapper.device)
    H, W = frame.depth.shape
    model = mapper._render_masks([obj], T_wc, frame.K, H, W)[0]
    det = mapper.segmenter(frame)
    k = max(range(len(det)), key=lambda j: int((det.masks[j] & model).sum()))
    return obj, i + 1, det, k, model


def _one_detection_replaced(segment, k, mask, person=None):
    """``segment`` with detection ``k`` replaced by ``mask`` and, with ``person``, a person detected there."""
    import dataclasses

    def replaced(frame):
        det = segment(frame)
        masks = det.masks.clone()
        masks[k] = mask.to(masks.device)
        if person is None:
            return dataclasses.replace(det, masks=masks)
        masks = torch.cat([masks, person.to(masks.device)[None]])
        scores = torch.cat([det.scores, det.scores[:1]])
        return dataclasses.replace(det, masks=masks, classes=det.classes + ["person"], scores=scores, ids=None)

    return replaced


def test_a_detection_showing_a_part_of_a_static_object_beside_its_model_does_not_move_it(compose_infer, sequence):
    """A detection that lies beside a static object's model (the legs its completed model lacks, seen under a
    person walking by: demo chair 2 at min_pixels 150) and has too few pixels to be more than a part of it is
    not association's, and is not used to re-solve the object near it (on the demo it moved chair 2 0.49 m): the
    object is held where it was, with no solve, and no object is started from the detection. (Where its place
    is seen empty instead, it may have moved, and it is fitted there: ``test_seen_empty``.) With the 32³ F1
    (``profile=proc32``), whose completed chair 2 lacks the legs: the default profile's 64³ model has them, so no
    detection lies beside it on this sequence; the rule is the same whatever the F1."""
    overrides = ["profile=proc32", "mapper.static_frames=2", "mapper.min_pixels=20"]
    mapper, seq = _mapper(compose_infer, sequence, overrides)
    obj, f, det, k, model = _static_with_detection(mapper, seq, len(seq) - 1)
    frame = seq[f]
    depth_ok = torch.isfinite(frame.depth) & (frame.depth > 0)
    beside = det.masks[k].cpu() & ~model.cpu() & depth_ok
    limit = mapper.cfg.min_visible * max(obj.seen) * int((model.cpu() & depth_ok).sum())
    per_row = beside.sum(1).flip(0).cumsum(0).flip(0)  # pixels of beside from each row down
    beside[: int((per_row >= 0.8 * limit).nonzero()[-1, 0]) + 1] = False  # its lowest part: the legs
    assert 20 <= int(beside.sum()) < limit, (int(beside.sum()), limit)
    # a person in front of the rest of it (else its place, seen without it, is empty: it may have moved)
    mapper.segmenter = _one_detection_replaced(mapper.segmenter, k, beside, person=model.cpu())
    tracked = []
    track = mapper._track_object
    mapper._track_object = lambda o, *a, **kw: (tracked.append(o.id), track(o, *a, **kw))[1]
    T, n = obj.T_world_object.clone(), len(mapper.objects)
    r = mapper.step(frame)
    assert obj.id not in tracked and torch.equal(obj.T_world_object, T), tracked  # no solve, no move
    assert len(mapper.objects) == n and not r.created and obj.id in r.held, r


def test_a_failed_check_of_a_mostly_hidden_static_object_is_no_evidence(compose_infer, sequence):
    """A static object whose detection shows a small part of it (a person in front) keeps its pose, checked
    against those pixels; where the check fails (too few of them to overlap its model by ``lost_iou``) the
    frame says nothing of the object: it is held, not counted as a missed frame towards being lost."""
    overrides = ["mapper.static_frames=2", "mapper.min_pixels=20"]
    mapper, seq = _mapper(compose_infer, sequence, overrides)
    obj, f, det, k, model = _static_with_detection(mapper, seq, len(seq) - 1)
    frame = seq[f]
    inside = det.masks[k].cpu() & model.cpu()
    rows = inside.any(1).nonzero()[:, 0]
    top = inside.clone()
    top[int(rows[0]) + max(int(0.15 * (rows[-1] - rows[0])), 1) :] = False  # the top of its backrest
    n_top = int((top & torch.isfinite(frame.depth) & (frame.depth > 0)).sum())
    assert 20 <= n_top < mapper.cfg.lost_iou * int(model.sum()), n_top
    mapper.segmenter = _one_detection_replaced(mapper.segmenter, k, top)
    T, missed = obj.T_world_object.clone(), obj.missed
    r = mapper.step(frame)
    assert obj.missed == missed and obj.id not in r.untracked + r.matched, r  # not a missed frame
    assert torch.equal(obj.T_world_object, T) and obj.id in r.held


@pytest.mark.parametrize("refresh", [True, False])
def test_a_static_object_seen_from_a_new_side_takes_that_view_as_its_reference(compose_infer, sequence, refresh):
    """A static object held where its reference view saw it, from a view that shares under
    ``reference_overlap`` of its points with that reference (here: the reference cut to the points on one side
    of the object's centre), takes this frame's view as its new reference, at the same pose; with
    ``reference_overlap=0`` the reference stays (it changes only with a solve's pose)."""
    import numpy as np
    from scipy.spatial import cKDTree

    from objmap.pipeline.objects import ReferenceView

    # the view alone as the reference (reference_surface adds the fused surface, which covers the other side)
    overrides = ["mapper.static_frames=2", f"mapper.reference_overlap={0.6 if refresh else 0.0}"]
    mapper, seq = _mapper(compose_infer, sequence, overrides + ["mapper.reference_surface=false"])
    obj, f, _, _, _ = _static_with_detection(mapper, seq, len(seq) - 1, still=True)
    assert obj.reference is not None
    pts = obj.reference.tree.data
    c = obj.T_world_object[:3, 3].cpu().numpy()
    half = pts[pts[:, 0] < np.median(pts[:, 0])]  # one side of it: about half of what the frame sees
    assert float(np.linalg.norm(half.mean(0) - c)) < 1.0
    cut = ReferenceView(obj.reference.T_world_object.clone(), cKDTree(half))
    obj.reference = cut
    T = obj.T_world_object.clone()
    r = mapper.step(seq[f])
    assert obj.id in r.matched and torch.equal(obj.T_world_object, T), r  # held still
    if refresh:
        assert obj.reference is not cut and len(obj.reference.tree.data) > len(half)
        assert torch.equal(obj.reference.T_world_object, T)
    else:
        assert obj.reference is cut


def test_an_object_started_from_a_cut_view_takes_the_scale_of_its_whole_views(compose_infer, sequence):
    """A static chair whose first detection is cut (the lower half of its mask dropped, the border test true
    for that mask; started at once, ``border_start_frames=1``) starts at the scale of the part it shows. Seen
    whole in the next three frames, each estimated as a new object would be, it takes the estimate of the
    median scale (``rescale_views=3``): its scale and the place of its recorded first pose come nearer the
    ground truth's, its TSDF surface (the volume resampled) still lies on the chair."""
    import dataclasses

    import numpy as np
    import trimesh
    from scipy.spatial import cKDTree

    from objmap.data.tum import TUMSequence
    from objmap.segmentation.gt import GTSegmenter

    def run():
        gt_seg, cut = GTSegmenter(), []

        def segment(frame):
            det = gt_seg(frame)
            if frame.index != 0:
                return det
            masks = det.masks.clone()
            rows = masks[k].any(1).nonzero()[:, 0]
            masks[k, int(rows.float().median()) :] = False  # its upper half: backrest and seat
            cut.append(masks[k].clone())
            return dataclasses.replace(det, masks=masks)

        overrides = ["mapper.border_start_frames=1", "mapper.rescale_views=3"]
        mapper, seq = _mapper(compose_infer, sequence, overrides, segmenter=segment)
        at_border = mapper._at_border
        mapper._at_border = lambda m: any(torch.equal(m.cpu(), c) for c in cut) or at_border(m)
        mapper.step(seq[0])
        obj = min(mapper.objects.values(), key=lambda o: float((o.T_world_object[:3, 3].cpu() - G[:3, 3]).norm()))
        assert obj.cut_start, "the chair was not started from its cut view"
        first = (obj.scale, mapper.state.objects[obj.id].trajectory[0][1][:3, 3].copy())
        for i in range(1, 4):
            mapper.step(seq[i])
        return mapper, obj, first

    seq = TUMSequence(sequence)
    chairs = {i: o for i, o in seq.objects.items() if o.cls == "chair"}
    gid = next(i for i, o in chairs.items() if float((o.T_world_object[-1] - o.T_world_object[0]).abs().max()) < 1e-6)
    info = chairs[gid]
    G = torch.linalg.inv(seq.gt_poses[0].double()) @ info.pose_at(float(seq.timestamps[0])).double()  # map world
    k = int((GTSegmenter()(seq[0]).ids == gid).nonzero()[0, 0])
    gt = trimesh.load(info.mesh_path, force="mesh")
    gt.apply_scale(info.scale)
    gt.apply_transform(G.numpy())
    tree = cKDTree(trimesh.sample.sample_surface(gt, 20000, seed=0)[0])

    mapper, obj, (s0, t0) = run()
    # (measured: 0.89 m from the cut view, 1.03 m from the whole ones, 1.03 m true)
    assert not obj.cut_start and abs(obj.scale - info.scale) < min(abs(s0 - info.scale), 0.05 * info.scale)
    t_first = mapper.state.objects[obj.id].trajectory[0][1][:3, 3]
    g = G[:3, 3].double().numpy()
    assert np.linalg.norm(t_first - g) < min(np.linalg.norm(t0 - g), 0.06), (t0, t_first, g)  # 27 cm -> 3 cm
    T = obj.T_world_object.cpu().numpy()
    world = (obj.scale * obj.volume.extract_mesh().vertices) @ T[:3, :3].T + T[:3, 3]
    assert np.median(tree.query(world)[0]) < 0.02


@pytest.mark.parametrize("surface", [False, True])
def test_the_motion_evidence_test_sees_every_side_fused_with_reference_surface(compose_infer, sequence, surface):
    """A static chair (its volume filled from a procedural chair's exact SDF) whose reference view saw only its
    front, checked on points of its back: against the view alone they share too little with it to judge (no
    verdict); with ``reference_surface`` its fused surface is part of the reference, so the points, where the
    chair is, show no motion (held), and moved 5 cm they show the motion. An object that is not static is
    tested against its reference view alone either way."""
    from scipy.spatial import cKDTree

    from objmap.fusion import voxel_centers
    from objmap.pipeline.mapper import _yaw
    from objmap.pipeline.objects import MappedObject, ReferenceView
    from objmap.tracking.objects import ObjectObservation
    from objmap.world.shapes import make_chair

    mapper, _ = _mapper(compose_infer, sequence, [f"mapper.reference_surface={str(surface).lower()}"])
    vol = mapper._new_volume()
    a = voxel_centers(vol.resolution, vol.size, dtype=torch.float64)
    c = torch.stack(torch.meshgrid(a, a, a, indexing="ij"), -1).reshape(-1, 3)
    vol.tsdf.copy_((make_chair(100001).sdf(c) / vol.truncation).clamp(-1, 1).reshape(vol.tsdf.shape).to(vol.tsdf))
    vol.weight.fill_(1.0)
    T = _yaw(0.4, torch.eye(4, dtype=torch.float64))
    T[:3, 3] = torch.tensor([0.5, -0.2, 2.0], dtype=torch.float64)
    z = torch.zeros(mapper.estimator.z0_dim, dtype=torch.float64)
    obj = MappedObject(1, "chair", 0.9, T.clone(), z, torch.zeros(mapper.estimator.z1_dim), vol, static=True)
    obj.mesh_tsdf = vol.extract_mesh()
    obj.history.append(T.clone())
    canon = torch.as_tensor(obj.mesh_tsdf.vertices, dtype=torch.float64)
    world = (0.9 * canon) @ T[:3, :3].T + T[:3, 3]
    front, back = world[canon[:, 2] > 0.15], world[canon[:, 2] < -0.15]
    obj.reference = ReferenceView(T.clone(), cKDTree(front.numpy()))
    empty = torch.zeros(0, 3, dtype=torch.float64)

    def verdict(points):
        obs = ObjectObservation(points, empty, torch.zeros(0, dtype=torch.float64), empty)
        return mapper._no_motion_evidence(obj, torch.eye(4, dtype=torch.float64), T, obs)[0]

    shift = torch.tensor([0.05, 0.0, 0.0], dtype=torch.float64)
    if not surface:
        assert verdict(back) is None
    else:
        assert verdict(back) is True and verdict(back + shift) is False
    obj.static = False
    assert verdict(back) is None


def test_the_final_mesh_keeps_the_fused_surface_where_seen_with_mesh_fused_weight(compose_infer, sequence):
    """``mesh_fused_weight=W``: the final completed mesh keeps the fused surface where the volume saw it W times
    (a shell behind it inside, whatever F1 says) and is F1's elsewhere; the poses are those of
    ``mesh_fused_weight=0``. The volume is replaced by an analytic sphere (radius 0.3) seen on its z > 0 side."""
    import numpy as np

    runs = {}
    for weight in (0.0, 2.0):
        mapper, seq = _mapper(compose_infer, sequence, [f"mapper.mesh_fused_weight={weight}"])
        for i in range(2):
            mapper.step(seq[i])
        runs[weight] = mapper
    for i, o in runs[2.0].objects.items():
        assert torch.equal(o.T_world_object, runs[0.0].objects[i].T_world_object)
    mapper = runs[2.0]
    oid = next(iter(mapper.objects))
    obj = mapper.objects[oid]
    vol, radius = obj.volume, 0.3
    R, size, trunc = vol.tsdf.shape[0], vol.size, vol.truncation
    c = (torch.arange(R, dtype=torch.float64) + 0.5) * (size / R) - size / 2
    X, Y, Z = torch.meshgrid(c, c, c, indexing="ij")
    d = torch.sqrt(X**2 + Y**2 + Z**2) - radius  # analytic signed distance, positive outside
    seen = Z > 0
    vol.tsdf.copy_(torch.where(seen, (d / trunc).clamp(-1, 1), torch.ones_like(d)).to(vol.tsdf.dtype))
    vol.weight.copy_(torch.where(seen & (d > -trunc), 3.0, 0.0).to(vol.weight.dtype))
    obj.features = None  # the volume changed: F1's features again

    f1 = mapper._completed_logits(obj, "prior")
    kept = mapper._completed_logits(obj, "prior", fused=True)
    gen = torch.Generator().manual_seed(0)
    u = torch.nn.functional.normalize(torch.randn(4000, 3, generator=gen, dtype=torch.float64), dim=-1)
    shell = (u * (radius - 0.25 * trunc)).float()  # a quarter of the truncation inside the surface
    top, bottom = shell[:, 2] > 0.1, shell[:, 2] < -0.1  # stencils all seen / never seen
    assert bool((kept(shell[top]) > 0).all())  # the seen surface kept, whatever F1 says
    assert not bool((f1(shell[top]) > 0).all())  # (which is not the sphere)
    assert torch.equal(kept(shell[bottom]), f1(shell[bottom]))  # F1's where nothing was seen
    f1_inside = f1(shell) > 0
    assert bool((kept(shell)[f1_inside] > 0).all())  # nothing F1 calls inside is removed

    mapper.finish()  # the final mesh is the one that keeps the fused surface
    again = mapper.completed_mesh(oid, resolution=mapper.cfg.final_mesh_resolution, fused=True)
    plain = mapper.completed_mesh(oid, resolution=mapper.cfg.final_mesh_resolution)
    assert np.array_equal(obj.mesh_completed.vertices, again.vertices)
    assert not (len(plain.vertices) == len(again.vertices) and np.allclose(plain.vertices, again.vertices))


def test_refine_trajectory_aligns_each_moved_objects_frames_to_its_final_surface(compose_infer, sequence):
    """``refine_trajectory``: the online poses are those of ``refine_trajectory=false``; at ``finish`` every
    object that moved gets, frame by frame, poses at which the points those frames kept lie nearer its final
    surface (the refinement's objective, measured on denser samples of the surface than its ICP's); an object
    that did not move keeps its trajectory exactly."""
    import numpy as np
    import trimesh
    from scipy.spatial import cKDTree

    runs = {}
    for refine in ("true", "false"):
        mapper, seq = _mapper(compose_infer, sequence, [f"mapper.refine_trajectory={refine}"])
        for i in range(len(seq)):
            mapper.step(seq[i])
        runs[refine] = mapper
    on, off = runs["true"], runs["false"]
    assert set(on.objects) == set(off.objects)
    online = {i: {k: T.copy() for k, (_, T) in r.trajectory.items()} for i, r in on.state.objects.items()}
    for i, r in off.state.objects.items():
        assert all(np.array_equal(T, online[i][k]) for k, (_, T) in r.trajectory.items())
    assert all(len(o.views) == len(on.state.objects[i].trajectory) for i, o in on.objects.items())
    assert all(not o.views for o in off.objects.values())  # nothing kept without it
    views = {i: dict(o.views) for i, o in on.objects.items()}
    on.finish()
    assert all(not o.views for o in on.objects.values())  # released: a second finish refines nothing twice
    moved = [i for i, o in on.objects.items() if o.travelled > on.cfg.static_translation]
    assert moved, "the demo's moving chair travels beyond static_translation in these frames"
    for i, obj in on.objects.items():
        rec = on.state.objects[i]
        if i not in moved:
            assert all(np.array_equal(T, online[i][k]) for k, (_, T) in rec.trajectory.items())
            continue
        dense = np.concatenate([trimesh.sample.sample_surface(m, 50000, seed=7)[0]
                                for m in (obj.mesh_tsdf, obj.mesh_completed)])  # fmt: skip
        tree = cKDTree(obj.scale * dense)

        def fit(T, k, kept=views[i], tree=tree):  # frame k's points' mean distance (capped) to the surface at T
            x = kept[k].double().numpy()
            p = (x - T[:3, 3]) @ T[:3, :3]
            return np.minimum(tree.query(p)[0], on.cfg.static_translation).mean()

        changed = [k for k, (_, T) in rec.trajectory.items() if not np.array_equal(T, online[i][k])]
        assert changed
        after = np.array([fit(rec.trajectory[k][1], k) for k in changed])
        before = np.array([fit(online[i][k], k) for k in changed])
        assert after.mean() < before.mean() and (after < before + 5e-4).all(), (before, after)
        if max(rec.trajectory) in changed:  # the object's current pose is its last frame's
            assert np.allclose(obj.T_world_object.cpu().numpy(), rec.trajectory[max(rec.trajectory)][1])


def test_a_relocalisation_starts_from_the_turn_its_own_shape_fits_best(compose_infer, sequence):
    """Where a relocalisation starts (``ObjectMapper._relocalisation_starts``): given the detection's estimate
    turned 90 degrees about up off where each mapped chair is, the search with the chair's own shape turns it
    back — the first start is the chair's pose itself, and the estimate as given is among the others; given its
    pose, the first start is that pose, unturned; nothing of the object changes, and with ``start_yaws=1`` the
    estimate alone is tried."""
    import dataclasses

    from objmap.pipeline.mapper import _yaw

    def angle(A, B):
        c = (float(torch.trace(A[:3, :3].T @ B[:3, :3])) - 1) / 2
        return math.degrees(math.acos(max(-1.0, min(1.0, c))))

    mapper, seq = _mapper(compose_infer, sequence)
    for i in range(2):
        mapper.step(seq[i])
    frame = seq[1].to(mapper.device)
    _, _, T_cam = mapper.state.camera_poses()
    T_wc = torch.as_tensor(T_cam[-1], dtype=torch.float64, device=mapper.device)
    H, W = frame.depth.shape
    det = mapper.segmenter(frame)
    assert len(mapper.objects) >= 2
    for obj in mapper.objects.values():
        model = mapper._render_masks([obj], T_wc, frame.K, H, W)[0]
        k = max(range(len(det)), key=lambda j: int((det.masks[j] & model).sum()))
        T = obj.T_world_object.clone()
        turned = T @ _yaw(math.pi / 2, T)
        assert abs(angle(T, turned) - 90.0) < 1e-6
        starts = mapper._relocalisation_starts(obj, frame, T_wc, det.masks[k], turned)
        assert 2 <= len(starts) <= 4 and any(S is turned for S in starts), len(starts)
        assert angle(T, starts[0]) < 1e-4 and torch.allclose(starts[0][:3, 3], T[:3, 3]), (obj.id, angle(T, starts[0]))
        assert mapper._relocalisation_starts(obj, frame, T_wc, det.masks[k], T)[0] is T
        assert torch.equal(obj.T_world_object, T)  # nothing of the object changes
    mapper.cfg = dataclasses.replace(mapper.cfg, start_yaws=1)
    assert mapper._relocalisation_starts(obj, frame, T_wc, det.masks[k], turned) == [turned]
