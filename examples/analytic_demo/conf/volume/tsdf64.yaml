_target_: objmap.fusion.TSDFVolume
resolution: 64
size: 1.2
truncation: 0.05
