"""Each autopilot's dialect is detected from what it sends, and says what the companion must do
differently for it (here: whether its estimator's velocity is made consistent with its position)."""

from __future__ import annotations

from types import SimpleNamespace

from pymavlink.dialects.v20 import common as m2

from bridge.companion import Companion, CompanionConfig
from bridge.dialects import ArduPilot, PX4, UavSim, detect


def _hb(autopilot: int) -> m2.MAVLink_heartbeat_message:
    return m2.MAVLink_heartbeat_message(m2.MAV_TYPE_QUADROTOR, autopilot, 0, 0, 3, 3)


def test_the_dialect_comes_from_the_heartbeat_and_our_sitls_parameters():
    assert isinstance(detect(_hb(m2.MAV_AUTOPILOT_ARDUPILOTMEGA), {}), ArduPilot)
    assert type(detect(_hb(m2.MAV_AUTOPILOT_PX4), {})) is PX4
    assert isinstance(detect(_hb(m2.MAV_AUTOPILOT_PX4), {"UAV_THR_MAX": 40.0}), UavSim)


def test_the_real_autopilots_velocity_is_made_consistent_and_ours_is_flown_as_sent():
    def bandwidth(dialect, setting):  # noqa: ANN001
        c = Companion(SimpleNamespace(), None, CompanionConfig(velocity_bandwidth=setting))  # a link never used
        c.dialect = dialect
        return c.velocity_bandwidth()

    assert bandwidth(PX4(), None) == 20.0 and bandwidth(ArduPilot(), None) == 20.0
    assert bandwidth(UavSim(), None) is None  # our SITL's position and velocity are the same plant's
    assert bandwidth(PX4(), 0.0) is None  # the user turns it off
    assert bandwidth(UavSim(), 5.0) == 5.0  # or on
