# @package _global_
# The default profile (conf/infer.yaml, since session 32): map with 64^3 object volumes and a licence-clean 64^3 F1.
# profile=proc32 gives the 32^3 default of before.
# - F1: objmap/weights/completion_clean64.pt (procedural chairs only, trained here by
#   python train.py experiment=completion_clean64; its card: objmap/weights/completion_clean64.md). Unlike
#   profile=real64's weights it saw no ModelNet model, so it carries no research-only terms.
# - 64^3 volumes: that network's volume size (mapper.volume_resolution must match it).
# - mapper.estimator.lambda_z1 = 300: the dense refinement's prior on F1's code z1, taken from profile=real64 (the
#   same network and training recipe, whose F1 reads the shape from the volume: fitting z1 to one frame's points
#   bent its shape away from the chair); not swept again for these weights.
#   Measured in the README ("A licence-clean 64^3 F1").
mapper:
  volume_resolution: 64
  weights:
    completion: completion_clean64.pt   # a bare name: the shipped file in objmap/weights/
  estimator:
    lambda_z1: 300.0
