"""The synthetic world: procedural chairs and meshes (:mod:`~objmap.world.shapes`), furniture, rooms, a walking
person, the RGB-D renderer, analytic scenes, and the sequences written from them (:mod:`~objmap.world.sequence`,
``python -m objmap.world.make_sequence``).

What reads users' data (TUM RGB-D sequences, ShapeNet, folders of meshes) and the training-set caches stay in
:mod:`objmap.data`.
"""
