# A chair of seven boxes, about 0.8 m tall (objmap.world.analytic.toy_chair)
_target_: objmap.world.analytic.toy_chair
