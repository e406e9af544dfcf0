# torchvision Mask R-CNN trained on COCO (the paper's segmentation). Optional extra:
#   pip install objmap[maskrcnn]      (torchvision matching the installed torch)
# weights=DEFAULT downloads torchvision's COCO weights into the torch hub cache on first use;
# weights=/path/to/model.pth loads a state dict instead (no download).
_target_: objmap.segmentation.MaskRCNNSegmenter
weights: DEFAULT
# maskrcnn_resnet50_fpn (Mask R-CNN as in the paper) or maskrcnn_resnet50_fpn_v2 (newer, more accurate).
architecture: maskrcnn_resnet50_fpn
# COCO class names to keep: chair = label 62, person = label 1 of torchvision's COCO list.
classes: [chair, person]
# Minimum detection score, and the threshold that binarises the soft masks.
score_threshold: 0.5
mask_threshold: 0.5
# Drop masks with fewer pixels (after overlaps are resolved).
min_pixels: 50
# Give each pixel to the highest-scoring mask covering it, so no pixel is fused into two objects.
exclusive: true
# Where the network runs: cpu or cuda.
device: cpu
