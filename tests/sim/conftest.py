"""Shared simulator fixtures: one small scenario and one tiny recording per session."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def small_scenario():
    from v2imap.sim import build_scenario

    return build_scenario(seed=0, frames=4)


@pytest.fixture(scope="session")
def tiny_recording(tmp_path_factory):
    """Two frames, one small image per camera, ROS 2 sqlite3."""
    from v2imap.sim.recording import SimulateConfig, simulate

    out = tmp_path_factory.mktemp("sim") / "rec"
    cfg = SimulateConfig(seed=1, frames=2, camera_every=2, image_width=320, image_height=180,
                         previews=False)
    summary = simulate(cfg, out)
    return out, cfg, summary
