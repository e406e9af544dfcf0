# SDF samples of the deepsdf caches (python -m objmap.data.prepare task=deepsdf out=${cache_root} split=train|val).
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
