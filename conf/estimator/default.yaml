# objmap.tracking.objects.ObjectEstimatorConfig: the object estimator (initialisation, coarse and dense solves)
# of the mapper (infer.py: mapper.estimator.X=...) and of the end-to-end training (train.py task=pipeline:
# model.estimator.X=...), one config for both.
sigma: 0.01
lambda_s: 100.0
lambda_r0: 2.5
lambda_z0: 5.0
lambda_o: 100.0
lambda_r1: 1.0
lambda_z1: 1.0
n_points: 256       # mask points for the SDF / occupancy residuals
n_free: 128         # free-space samples in front of the measured depth (dense refinement)
free_margin: 0.03   # metres in front of the depth where free samples end
n_rays: 64          # sparse rays of the object's 2D box (rendering residuals)
n_samples: 16       # samples per ray
box_pad: 1.1
render_band: 0.1    # metres around the measured depth that a ray is sampled in
init_points: 1024   # points fed to F_n
min_points: 50      # fewer valid mask points: the object is not observed in this frame
coarse_iters: 5
dense_iters: 3
dense_max_rotation_deg: 20.0   # a dense refinement that turns the object further has diverged: its start (the coarse pose) stands (null: no bound)
dense_max_translation: 0.1     # ... or moves it further, in units of its size (canonical units)
rel_tol: 1.0e-8     # stop a solve once a step lowers the cost by at most this fraction
f0_autocast: auto   # F0 under bf16 autocast in coarse estimation: auto = where the device runs bf16 natively (bf16 | none force it)
