# @package _global_
# python infer.py profile=real64 [...]: map real chairs with 64^3 object volumes and the F1 trained on real ones.
# - F1: objmap/weights/completion_real64_jitter.pt (ModelNet10 + procedural chairs, trained under pose jitter;
#   its card: objmap/weights/completion_real64_jitter.md). ModelNet is for research use only (Princeton's terms),
#   and so are these weights: that is why this is not the default (the default F1 saw procedural chairs only).
# - 64^3 volumes: that network's volume size (mapper.volume_resolution must match it).
# - mapper.estimator.lambda_z1 = 300: the dense refinement's prior on F1's code z1 (default 1). This F1 reads its
#   shape from the volume; fitting z1 to one frame's points bends the shape away from the chair (offline, 10
#   ModelNet10 test chairs at one view: IoU 0.487 with z1 = 0, 0.246 fitted under weight 1, 0.437 under 30, 0.482
#   under 300), and the run's masks (association, verification) are drawn from the fitted code's shape.
#   Measured in the README ("Mapping real chairs: profile=real64").
mapper:
  volume_resolution: 64
  weights:
    completion: completion_real64_jitter.pt   # a bare name: the shipped file in objmap/weights/
  estimator:
    lambda_z1: 300.0
