# python infer.py [key=value ...]
# Maps an RGB-D sequence in the TUM layout with the object mapper (objmap.pipeline.mapper) and the shipped
# networks. With no arguments: the demo sequence of the synthetic world (built once into the cache).
# Outputs go to the Hydra run directory (hydra.run.dir=DIR moves it).
defaults:
  - segmentation: gt
  - _self_
  - estimator@mapper.estimator: default   # conf/estimator/default.yaml: the object estimator's stages (shared with train.py task=pipeline)
  - profile: e2e64_replay   # conf/profile/: e2e64_replay (the default since session 33): 64^3 volumes and clean64's F1 fine-tuned end to end through the mapper's stages with its offline data replayed; clean64 (the default of session 32): 64^3 and the 64^3 F1 of procedural chairs only; proc32: 32^3 and the 32^3 F1 (= ~profile, this file's own values); e2e64: clean64's F1 fine-tuned end to end without the replay (better in the mapper, worse offline); real64: the F1 trained on real chairs (research-only weights)

data:
  root: null            # a TUM-layout folder (rgb.txt, depth.txt, camera.json or a fr1/fr2/fr3 folder name)
  demo:                 # used when root is null
    preset: demo
    seed: 0
    cache: ${oc.env:OBJMAP_CACHE,.cache/objmap}/sequences
  start: 0
  stop: null
  stride: 1
  downsample: 1         # map every n-th pixel (2: a 640x480 TUM sequence at 320x240; intrinsics follow)
  intrinsics: null      # fr1 | fr2 | fr3 | default: overrides camera.json
  depth_factor: null    # depth PNG units per metre (default: camera.json's, else 5000)

mapper:                 # objmap.pipeline.mapper.MapperConfig (the paper's defaults)
  mapped_classes: [chair]
  ignored_classes: [person]
  iou_threshold: 0.15    # least detection/model mask IoU of an association (see MapperConfig: measured on the demo)
  lost_iou: 0.2           # a refined model overlapping its detection less: not tracked in that frame
  lost_after: 3           # frames in a row without a usable estimate before an object is lost
  min_pixels: 150        # fewest mask pixels with depth to start or track an object (300 before session 25: far chairs unmapped; README)
  confirm_frames: 3       # a new object is tentative until tracked in this many frames; one in view and not tracked before is removed (1: keep all)
  reloc_iou: 0.1          # a lost object whose model, placed at a detection's estimate, overlaps it this much is fitted to it (kept if it verifies)
  reloc_scale_ratio: 1.3  # ... and whose scale agrees within this factor (matched by shape, not by where it was)
  duplicate_distance: 0.5 # ... or lies within this many scales of the estimate (tried first: a failed association)
  reloc_max_candidates: 3 # most objects fitted to one unmatched detection in a frame
  static_frames: 5        # an object is static once its pose stayed within these over its last static_frames tracked frames:
  static_translation: 0.03   # metres (the demo's static chairs: 1 cm median over 5 frames, the moving one 6 cm)
  static_rotation_deg: 5.0   # degrees (static: 1.2-1.8 median; moving: 10)
  static_solve_every: 5   # pose solves of a static object every N frames; in between its pose is kept (verified) and fused
  static_in_camera: true  # track the camera against the static objects too (false: background only)
  nocs_restart: true      # a moving object's coarse solve starts from F_n + Umeyama's pose where F0 fits the frame better there
  border_pixels: 2        # a detection this close to the image border is cut by it: a static object so seen keeps its pose
  border_start_frames: 10 # a cut detection no object explains starts one only after this many frames in a row at the same place (0: never)
  rescale_views: 3        # an object started from a cut view is estimated again (scale free) in this many whole views and takes the median scale's (0: never)
  rescale_ratio: 0.1      # ... if it differs from its own by more than this fraction
  static_average: 10      # a static object's pose: the mean of its last N solves within the static thresholds (motion test)
  motion_confirm: 2       # solves in a row beyond the static thresholds (agreeing) that move a static object (1: one solve does)
  motion_evidence: 0.3    # a solve moves an object only if its points, aligned rigidly to its reference view, fit it this fraction better moved than still (0: always)
  motion_wide_reach: 3.0   # ... where its alignment fits no better than still, a second look aligns coarse to fine from this multiple of static_translation (a large motion between frames; null: none)
  motion_solve_weight: 0.1  # where the points show motion: the pose is the alignment's, pulled this fraction towards the solve's (1: the solve's)
  motion_solve_weight_rotation: 0.3  # the same for the rotation (null: motion_solve_weight's)
  reference_overlap: 0.0  # > 0: a static object held still, seen whole with under this fraction of its points near its reference view's, takes this view as its reference (off: README)
  reference_surface: true  # a static object's motion evidence test also compares the points with its fused surface (every side seen), not only its reference view (false: the view alone; README)
  start_yaws: 4  # a new object's coarse solve from F_n's pose turned about up by k*360/n degrees; the lowest cost is taken; a relocalisation's turn is searched with the object's own shape
  settle_new: true  # a new object's first pose solved again (coarse, then dense) before the next frame
  reorient_margin: 0.2  # at the end, a static object turned by k*90 deg about up where F0 fits its fused surface 20% better (null: never)
  min_visible: 0.5        # a static object whose detection covers less than this of what it usually covers of its model is mostly hidden: pose kept
  partial_containment: 0.8  # a left-over detection this much inside a left-over object's projection is that object, seen in part
  volume_resolution: 32   # each object's canonical TSDF: must match the completion network's training volume
  volume_size: 1.1
  truncation_voxels: 1.5
  fusion_interpolation: nearest   # depth look-ups of the objects' fusion: nearest (Open3D's) | bilinear | edge_aware (bilinear except across depth edges); README: measured
  mesh_code: prior       # F1's code for the final completed meshes: prior (z1 = 0) | fitted (the dense refinement's z1); README: measured
  mesh_fused_weight: 8.0  # the final completed meshes keep the fused surface where seen this many times, F1 adds the rest (0: F1 alone, the paper's; README: measured)
  refine_trajectory: true # at the end, a moved object's trajectory is aligned frame by frame to its final surface (README: measured)
  visibility_stride: 8    # pixels between the rays of the ray-vs-box visibility test
  mesh_every: 10
  mesh_resolution: 48     # marching-cubes grid of the run's completed meshes (the masks of association and verification)
  final_mesh_resolution: 96   # the final completed mesh's (written and evaluated; trajectories unchanged); README: measured
  coarse_every: 1
  device: auto          # auto: CUDA when present | cpu | cuda | cuda:N
  weights: {nocs: null, deepsdf: null, completion: null}   # null: the shipped weights
  camera: {}            # objmap.tracking.camera.CameraTrackerConfig overrides

viz: null               # rerun: also record <run dir>/map.rrd (pip install 'objmap[viz]'; open with: rerun map.rrd)

output:
  flush_every: 10       # frames between crash-safe writes of the outputs
  summary: true         # summary.png
  tensorboard: true

seed: 0
threads: auto           # torch threads: auto = one per core this process may use (affinity, cgroup quota; OMP_NUM_THREADS wins)

hydra:
  run:
    dir: outputs/infer/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
