# No segmentation: no detections, so the camera is tracked against the whole scene and no object is mapped
# (segmentation=none: real TUM sequences without masks when torchvision is not installed, or camera tracking
# alone). The people of a dynamic scene are then not masked out of tracking.
_target_: objmap.segmentation.NoSegmenter
