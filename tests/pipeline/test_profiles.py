"""``infer.py profile=NAME`` (``conf/profile/``): each profile composes, names weights that exist, and its volume
matches the completion network it names, so ``python infer.py profile=NAME`` builds a mapper."""

from __future__ import annotations

from pathlib import Path

import pytest

from objmap.networks.io import load_weights, resolve_weights
from objmap.segmentation.gt import GTSegmenter

ROOT = Path(__file__).resolve().parents[2]
PROFILES = sorted(p.stem for p in (ROOT / "conf" / "profile").glob("*.yaml"))


def test_there_are_profiles():
    assert {"clean64", "e2e64_replay", "proc32", "real64"} <= set(PROFILES)


def test_the_default_profile_is_e2e64_replay(compose_infer, sequence):
    from objmap.pipeline.run import mapper_config

    default = mapper_config(compose_infer(sequence).mapper)
    assert default == mapper_config(compose_infer(sequence, ["profile=e2e64_replay"]).mapper)
    assert default.weights["completion"] == "completion_e2e64_replay.pt"
    assert default != mapper_config(compose_infer(sequence, ["profile=proc32"]).mapper)


@pytest.mark.parametrize("name", PROFILES)
def test_a_profile_builds_a_mapper_with_its_networks(compose_infer, sequence, name, tmp_path, monkeypatch):
    from objmap.pipeline.mapper import ObjectMapper
    from objmap.pipeline.run import mapper_config

    monkeypatch.chdir(tmp_path)  # the profile's weights are found from any folder
    cfg = mapper_config(compose_infer(sequence, [f"profile={name}"]).mapper)
    bare = mapper_config(compose_infer(sequence, ["~profile"]).mapper)  # infer.yaml's own values
    assert (cfg != bare) == (name != "proc32")  # every profile but proc32 (infer.yaml's own) changes something
    for net, path in (cfg.weights or {}).items():
        if path is not None:
            assert resolve_weights(path, net).is_file(), f"profile {name}: {net} weights {path} not found"
    completion = load_weights((cfg.weights or {}).get("completion"), "completion")
    assert completion.resolution == cfg.volume_resolution
    mapper = ObjectMapper(cfg, GTSegmenter())  # refuses a volume that does not match the network
    assert mapper.nets["completion"].resolution == cfg.volume_resolution


def test_an_override_after_the_profile_wins(compose_infer, sequence):
    cfg = compose_infer(sequence, ["profile=real64", "mapper.estimator.lambda_z1=2.5"])
    assert cfg.mapper.estimator.lambda_z1 == 2.5 and cfg.mapper.volume_resolution == 64


def test_a_volume_that_does_not_match_the_network_names_the_fix(compose_infer, sequence):
    from objmap.pipeline.mapper import ObjectMapper
    from objmap.pipeline.run import mapper_config

    cfg = mapper_config(compose_infer(sequence, ["profile=real64", "mapper.volume_resolution=32"]).mapper)
    with pytest.raises(ValueError, match=r"mapper.volume_resolution=64"):
        ObjectMapper(cfg, GTSegmenter())
