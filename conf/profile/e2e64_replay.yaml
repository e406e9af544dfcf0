# @package _global_
# python infer.py profile=e2e64_replay [...]: 64^3 object volumes and the clean64 F1 fine-tuned end to end through
# the mapper's own stages with its offline training set replayed beside every batch, licence-clean like it.
# - F1: objmap/weights/completion_e2e64_replay.pt (from completion_clean64.pt by python train.py
#   experiment=pipeline_finetune64_replay: BackProject -> NocsInit -> the coarse solve with F0 -> TSDFFusion of
#   1-10 frames with the estimated poses, nearest depth look-ups as the mapper fuses -> F1, plus four offline items
#   of completion_clean64's cache a step; procedural chairs only; F_n and F0 frozen; its card:
#   objmap/weights/completion_e2e64_replay.md).
# - 64^3 volumes and lambda_z1 = 300 as clean64.
#   Measured in the README ("The end-to-end fine-tune at 64³").
mapper:
  volume_resolution: 64
  weights:
    completion: completion_e2e64_replay.pt   # a bare name: the shipped file in objmap/weights/
  estimator:
    lambda_z1: 300.0
