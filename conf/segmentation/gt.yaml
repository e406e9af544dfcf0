# Instance masks from the sequence's masks/ folder (synthetic sequences, or a detector's output: one detection
# per instance id, its score from the frame's JSON, else 1). A sequence without masks/ is refused at the start:
# use segmentation=maskrcnn there.
# Class names are normalised to COCO's vocabulary: the synthetic world's "human" is reported as "person".
_target_: objmap.segmentation.GTSegmenter
# Keep only these classes (either spelling: "human" == "person"); null keeps every class in instances.json.
classes: [chair, person]
# Drop instances covering fewer pixels (fragments at the image border or seen through gaps).
min_pixels: 50
# Drop instances scored below this (scores come from a detector's per-frame masks/<depth stem>.json; 1 without).
min_score: 0.0
# Extra class-name mappings applied before the built-in aliases, e.g. {armchair: chair}.
class_map: {}
