"""`vtt.config.to_dict` / `from_dict`: the round trip and what older saved configs mean."""

from __future__ import annotations

import pytest

from vtt.config import from_dict, preset, to_dict


def test_round_trip():
    cfg = preset("cpu", fusion={"name": "mult", "patch_init": "conv"}, seed=3)
    assert from_dict(to_dict(cfg)) == cfg


def test_a_config_from_before_center_patches_and_patch_init_keeps_its_meaning():
    data = to_dict(preset("cpu"))
    del data["fusion"]["center_patches"], data["fusion"]["patch_init"]
    cfg = from_dict(data)
    assert cfg.fusion.center_patches is False and cfg.fusion.patch_init == "conv"


@pytest.mark.parametrize(("section", "key", "value"), [("fusion", "feature_norm", True),
                                                       ("latent", "encoder_lr", 1e-4)])
def test_a_config_of_the_removed_feature_norm_is_refused_by_name(section, key, value):
    data = to_dict(preset("cpu"))
    data[section][key] = value
    with pytest.raises(ValueError, match=key):
        from_dict(data)
