# @package _global_
# F1 on 64^3 volumes trained under pose jitter (issues 12 and 13), from objmap/weights/completion_real64_mirror.pt:
#   python train.py experiment=completion_real64_jitter
# In the mapper an object's volume is fused in the frame of its estimated pose, not of the true one: F_n + Umeyama
# alone is off by a median 5-6 degrees, 2-2.5% of the size and 2% in scale (objmap/weights/nocs.md), and the
# coarse and dense solves leave part of it. The mirror weights learnt that a chair's symmetry plane is the plane
# x = 0 of the volume, and lose in the mapper what they gained offline (session 21: demo IoU 0.531 -> 0.485 on one
# chair, the rooms' mover 3.3 -> 11.5 cm). Here half the training items are seen in a frame moved by a random
# similarity (data.pose_jitter: the volume resampled over its observed voxels, query points and cloud moved
# alike), so the net learns to complete a chair that is a few degrees and centimetres off the canonical frame.
# Measured before the run (python -m objmap.eval.nets ... pose_jitter=4,0.015,0.03 scores the same; here 40
# ModelNet10 test chairs at one view): the ctx weights keep their IoU in a jittered frame (0.496 -> 0.501), the
# mirror weights lose it (0.521 -> 0.490). A first run resampled with plain trilinear reads, which halved the
# observed occupancy of one-view volumes (tsdf_sample's observed_only now keeps it); it was stopped.
# Same data as completion_real64_all (the mix_real64 cache of 1297 shapes; its command is there).
# ModelNet is for research use only (Princeton's terms): weights trained on it are too (see the model card).
defaults:
  - completion_real64_mirror
  - _self_

init_weights: objmap/weights/completion_real64_mirror.pt
data:
  pose_jitter:
    prob: 0.5
    rotation_deg: 4.0      # median angle 2.7 degrees
    translation: 0.015     # per axis: median offset 0.023 of the chair's diagonal
    scale: 0.03            # median scale error 2%
model:
  lr_net: 3.0e-4
trainer:
  max_epochs: 2            # the cosine's length; the run was stopped after epoch 1 for time
  max_steps: 810           # 1 epoch of 810 steps: what the shipped weights saw
  check_val_every_n_epoch: 1
  max_time: "00:01:10:00"
