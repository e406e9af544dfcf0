"""objmap: object-level mapping of dynamic scenes from RGB-D video with learned shape completion."""

__version__ = "0.1.0"
