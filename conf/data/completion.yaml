# Fused partial TSDF volumes, partial clouds and occupancy queries (python -m objmap.data.prepare task=completion).
# Both task=completion (F1) and task=conet (the ConvONet-style baseline) train on it.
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
extra_train_roots: []     # more cache roots trained on too (same split; e.g. ${cache_root}/few_views)
