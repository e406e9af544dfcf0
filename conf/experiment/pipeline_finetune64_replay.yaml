# @package _global_
# The end-to-end fine-tune at 64^3 (experiment=pipeline_finetune64) with its offline training set replayed
# beside every batch (issue 13):
#   OMP_NUM_THREADS=1 python train.py experiment=pipeline_finetune64_replay
# pipeline_finetune64 made F1 better in the mapper and worse offline (procedural one-view IoU 0.720 -> 0.652):
# it learnt the mapper's volumes and forgot the ones fused with the true poses. Here every batch of two
# snippets comes with four items of the offline cache F1 was trained on (completion_clean64's: 800 procedural
# chairs at 64^3, mirrored and pose-jittered as there), whose occupancy loss (code 0) is added with weight
# model.lambda_replay. The replay cache is the one of experiment=completion_clean64 (built first when missing;
# its command there).
defaults:
  - pipeline_finetune64
data:
  replay:
    root: ${cache_root}/proc64
    cache_shapes: 800
    cache_settings: {seed: 2, views: "1,1,2,5,10", resolution: 64}
    n_points: 4096
    batch_size: 4
    mirror_prob: 0.5
    pose_jitter: {prob: 0.5, rotation_deg: 4.0, translation: 0.015, scale: 0.03}
model:
  lambda_replay: 1.0
