# @package _global_
# python infer.py profile=e2e64 [...]: the default profile (clean64: 64^3 object volumes) with its F1 fine-tuned
# end to end through the mapper's own stages, licence-clean like it.
# - F1: objmap/weights/completion_e2e64.pt (from completion_clean64.pt by python train.py
#   experiment=pipeline_finetune64: BackProject -> NocsInit -> the coarse solve with F0 -> TSDFFusion of 1-10
#   frames with the estimated poses, nearest depth look-ups as the mapper fuses -> F1; procedural chairs only;
#   F_n and F0 frozen; its card: objmap/weights/completion_e2e64.md).
# - 64^3 volumes and lambda_z1 = 300 as clean64.
#   Measured in the README ("The end-to-end fine-tune at 64³").
mapper:
  volume_resolution: 64
  weights:
    completion: completion_e2e64.pt   # a bare name: the shipped file in objmap/weights/
  estimator:
    lambda_z1: 300.0
