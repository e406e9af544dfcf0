# SDF samples of the deepsdf caches (${cache_root}/deepsdf/<split>). train.py builds a missing, interrupted or short
# cache before training, with a progress bar and resumably (the code of python -m objmap.data.prepare task=deepsdf
# out=${cache_root} split=train|val limit=...), unless build_missing=false.
_target_: objmap.training.deepsdf.DeepSDFDataModule
root: ${cache_root}
split: train
val_split: val
n_points_per_item: 2048
shapes_per_batch: 16
epoch_repeats: 1
n_val_shapes: 4
val_points: 8192
num_workers: 0
cache_shapes: 300         # shapes of the training cache, the first of the split (null: the cache as it is, never built)
val_cache_shapes: 20      # shapes of the validation cache
cache_settings: {}        # prepare settings of both caches beyond the defaults (DeepSdfConfig), e.g. +data.cache_settings.n_points=5000; workers=2: two processes
val_root: null            # the validation cache's root and settings (null: root and cache_settings)
val_cache_settings: null
build_missing: true       # false: a missing or short cache is a DataError naming the prepare command
overwrite_cache: false    # true: regenerate a cache made with other settings (false: refused, naming the settings)
