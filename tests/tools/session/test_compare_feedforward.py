"""`finhil compare`'s feedforward controller: the single ψ̇–ż image with the turn feedforward
block, on the same vehicle and outputs, its stern read at the measured bearing rate and its
rudder at the command (the default)."""

from __future__ import annotations

from pathlib import Path

from finhil.tools.session.compare import feedforward_configs
from finhil.tools.session.config import load_config


def test_the_feedforward_controller_is_the_single_image_with_the_block(tmp_path_factory,
                                                                      tmp_path: Path) -> None:
    from builds import shared_image

    single = load_config(shared_image(tmp_path_factory))
    cfgs = feedforward_configs(tmp_path, single)
    assert list(cfgs) == ["psi-zdot-feedforward"]
    cfg = cfgs["psi-zdot-feedforward"]
    ff = cfg.image.feedforward
    assert ff is not None and single.image.feedforward is None
    assert ff.source == ("measured", "command")
    assert cfg.image.A == single.image.A and cfg.vehicle is single.vehicle
    assert cfg.image_path.exists() and cfg.outputs == single.outputs
