_target_: objmap.fusion.TSDFVolume
resolution: 128
size: 1.2          # metres, cube centred on the scene origin
truncation: 0.03   # metres
