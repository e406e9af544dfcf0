# python examples/analytic_demo/run.py [key=value ...]
# The foundation demo: fuses an analytic scene seen from known cameras into a TSDF
# volume and reports the mesh error against the exact surface.
defaults:
  - scene: toy_chair
  - volume: tsdf128
  - _self_

camera:
  _target_: objmap.world.analytic.CameraSpec
  width: 320
  height: 240
  fx: 300.0
  fy: 300.0
  cx: 159.5
  cy: 119.5

orbit:
  _target_: objmap.world.analytic.OrbitSpec
  n_views: 12
  radius: 1.6
  elevation_deg: 30.0

depth_noise: 0.0  # metres, Gaussian, on valid pixels
seed: 0

hydra:
  run:
    dir: outputs/analytic_demo/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
