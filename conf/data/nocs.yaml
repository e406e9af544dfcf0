# Partial chair point clouds with canonical coordinates and poses (the nocs caches, ${cache_root}/nocs/<split>).
# train.py builds a missing, interrupted or short cache before training, with a progress bar and resumably (the code
# of python -m objmap.data.prepare task=nocs out=${cache_root} split=train|val limit=...), unless build_missing=false.
_target_: objmap.training.nocs.NocsDataModule
root: ${cache_root}
train_split: train
val_split: val
batch_size: 16
num_workers: 0
in_memory: true
extra_train_roots: []   # more caches trained on too (their train_split): a root, or {root, cache_shapes, cache_settings} to have it built
cache_shapes: 300       # shapes of the training cache, the first of the split (null: the cache as it is, never built)
val_cache_shapes: 20    # shapes of the validation cache
cache_settings: {}      # prepare settings of the caches beyond the defaults (NocsConfig), e.g. +data.cache_settings.outlier_fraction=0.2
build_missing: true     # false: a missing or short cache is a DataError naming the prepare command
overwrite_cache: false  # true: regenerate a cache made with other settings (false: refused, naming the settings)
