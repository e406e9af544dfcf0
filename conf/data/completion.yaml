# Fused partial TSDF volumes, partial clouds and occupancy queries (the completion caches,
# ${cache_root}/completion/<split>). Both task=completion (F1) and task=conet (the ConvONet-style baseline) train on
# it. train.py builds a missing, interrupted or short cache before training, with a progress bar and resumably (the
# code of python -m objmap.data.prepare task=completion out=${cache_root} split=train|val limit=...), unless
# build_missing=false.
_target_: objmap.training.completion.CompletionDataModule
root: ${cache_root}
split: train
val_split: val
n_points: 2048           # query points per item (half uniform in the cube, half near the surface)
batch_size: 16
val_batch_size: 4
val_limit: null          # validation observations (null: the whole val cache)
num_workers: 0
mirror_prob: 0.0          # probability of mirroring a training item across x = 0 (the chairs are symmetric)
pose_jitter:              # a random similarity of the canonical frame per training item (the mapper's pose errors)
  prob: 0.0               # probability of jittering an item (0: never)
  rotation_deg: 3.0       # std of the angle about a random axis, degrees
  translation: 0.02       # std of each translation component (the chair's diagonal is 1)
  scale: 0.03             # std of log scale
extra_train_roots: []     # more caches trained on too (same split): a root, or {root, cache_shapes, cache_settings} to have it built
cache_shapes: 400         # shapes of the training cache, the first of the split (null: the cache as it is, never built)
val_cache_shapes: 20      # shapes of the validation cache
cache_settings: {}        # prepare settings of the caches beyond the defaults (CompletionConfig), e.g. +data.cache_settings.resolution=64
build_missing: true       # false: a missing or short cache is a DataError naming the prepare command
overwrite_cache: false    # true: regenerate a cache made with other settings (false: refused, naming the settings)
val_root: null            # the validation cache's root and settings (null: root and cache_settings)
val_cache_settings: null
