# Ground-truth instance masks from the sequence's masks/ folder (synthetic sequences; one detection per
# instance id, score 1). A sequence without masks/ is refused at the start: use segmentation=maskrcnn there.
# Class names are normalised to COCO's vocabulary: the synthetic world's "human" is reported as "person".
_target_: objmap.segmentation.GTSegmenter
# Keep only these classes (either spelling: "human" == "person"); null keeps every class in instances.json.
classes: [chair, person]
# Drop instances covering fewer pixels (fragments at the image border or seen through gaps).
min_pixels: 50
# Extra class-name mappings applied before the built-in aliases, e.g. {armchair: chair}.
class_map: {}
