# Snippets of a moving chair seen by a moving camera with depth noise (the pipeline caches,
# ${cache_root}/pipeline/<split>), for train.py task=pipeline. Built before training when missing (resumably; the
# code of python -m objmap.data.prepare task=pipeline out=${cache_root} split=train|val limit=...), unless
# build_missing=false.
_target_: objmap.training.pipeline.PipelineDataModule
root: ${cache_root}
split: train
val_split: val
n_points: 2048           # query points per snippet
batch_size: 2            # snippets per step (each runs every stage on each of its frames)
num_workers: 0
cache_shapes: 100        # training shapes (2 snippets each)
val_cache_shapes: 10
cache_settings: {}       # prepare settings beyond PipelineConfig's defaults (frames, trans_per_frame, ...)
build_missing: true
overwrite_cache: false
replay: null             # or a completion data module's settings ({root, cache_shapes, cache_settings, n_points, batch_size, ...}): offline F1 items beside every batch (model.lambda_replay)
