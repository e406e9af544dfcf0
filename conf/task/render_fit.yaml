# @package _global_
# Fit a coordinate SDF of the analytic toy chair to its depth images through the rendering loss.
defaults:
  - override /data: analytic_depth
  - override /model: render_fit
