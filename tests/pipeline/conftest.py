"""Fixtures of the mapper tests: a short demo sequence (built once per session) and the infer config."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from objmap.world.sequence import demo_preset, write_sequence

ROOT = Path(__file__).resolve().parents[2]
#: frames of the short demo sequence
FRAMES = 5


@pytest.fixture(scope="session")
def sequence(tmp_path_factory):
    """The demo preset cut to :data:`FRAMES` frames (three chairs, chair 1 moving, a person)."""
    cfg = demo_preset()
    cfg.frames = FRAMES
    out = tmp_path_factory.mktemp("seq") / "demo5"
    write_sequence(cfg, out)
    return out


@pytest.fixture
def compose_infer():
    """``compose_infer(root, overrides)``: ``conf/infer.yaml`` composed for the sequence at ``root``."""

    def compose_for(root, overrides=()):
        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            return compose("infer", overrides=[f"data.root={root}", "output.flush_every=2", *overrides])

    return compose_for
