r"""The paper's experiments as benchmarks (Sec. IV), each ``python -m objmap.bench.<name> [key=value ...]``.

- :mod:`objmap.bench.timing`: the mapper's time per component and per frame at 320x240, beside the paper's table.
- :mod:`objmap.bench.reconstruction`: TSDF, DeepSDF, ConvONet and ours against the number of views (Sec. IV-A).
- :mod:`objmap.bench.object_tracking`: ours, the prior-only and NOCS ablations and Open3D's ICP, coloured ICP and
  RGB-D odometry at frame gaps 1, 2 and 4 (Sec. IV-B, Table I).
- :mod:`objmap.bench.camera_tracking`: objmap's camera on the background against Open3D's RGB-D odometry on the
  whole frame, in dynamic scenes and on real TUM frames.

Each writes into its output folder (``out=DIR``; default a dated folder under ``outputs/bench/<name>/``)
``results.json`` (:func:`objmap.bench.results.write_results`: ``{"benchmark", "quick", "command", "machine",
"date", "n", "results", "paper"}``), ``results.md`` (the table it prints) and ``plot.png``, and has
``quick=true`` for routine runs. The paper's figures appear beside ours under ``"paper"``, labelled as the
paper's, never in place of a measurement.
"""
