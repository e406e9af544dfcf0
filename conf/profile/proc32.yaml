# @package _global_
# python infer.py profile=proc32 [...]: the default until session 32 — 32^3 object volumes and the 32^3 F1 of
# procedural chairs (objmap/weights/completion.pt, trained by python train.py task=completion; its card:
# objmap/weights/completion.md), the dense refinement's prior on z1 at its weight 1. These are conf/infer.yaml's
# own values and the dataclasses' defaults (`~profile`, no profile, gives the same); the README's figures measured before
# session 32 under "the default" are of this profile. Faster than the default with F0 in float32 (as chosen where
# bf16 is emulated): 0.85 against 1.02 s a frame on the demo (Zen 5 EPYC, alone; F1's encoding 27 against 123 ms),
# as fast with native bf16 (0.709 against 0.717), and with worse shapes (the README: "A licence-clean 64^3 F1").
mapper:
  volume_resolution: 32
  weights:
    completion: null   # the shipped default: objmap/weights/completion.pt
  estimator:
    lambda_z1: 1.0
