# A chair of seven boxes, about 0.8 m tall (objmap.data.analytic.toy_chair)
_target_: objmap.data.analytic.toy_chair
