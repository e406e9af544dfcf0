# Partial chair point clouds with canonical coordinates and poses (objmap.data.prepare task=nocs).
_target_: objmap.training.nocs.NocsDataModule
root: ${cache_root}
train_split: train
val_split: val
batch_size: 16
num_workers: 0
in_memory: true
extra_train_roots: []   # more caches trained on too (their train_split), e.g. one made with outlier_fraction=0
