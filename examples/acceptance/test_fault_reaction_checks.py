"""The documented fault reactions (docs/faults.md): each fault, the state and FW_STATUS bit the
firmware must show, and within how long (the firmware's own parameters, in periods)."""

from __future__ import annotations

import math

from finhil.firmware_sim.app import FaultBit, Params, State
from finhil.tools.testing import Hil

P = Params()


def test_a_stale_sensor_fails_safe_within_fs_sens_tmo(active: Hil) -> None:
    active.inject("sensor.depth_rate", "off")
    limit = (P.sensor_timeout + 2) * active.cfg.period_s  # the frame's last period and SYNC
    took = active.run_until(lambda h: h.state == State.FAILSAFE, timeout_s=5.0)
    active.measure("failsafe_after_sensor_off_s", took, max=limit, unit="s")
    active.measure("sensor_stale_bit", bool(active.faults >> FaultBit.SENSOR_STALE & 1),
                   equals=True)


def test_a_corrupt_sensor_frame_fails_safe(active: Hil) -> None:
    active.inject("frame.SENS_DEPTH", "corrupt")
    limit = (P.sensor_timeout + 2) * active.cfg.period_s
    took = active.run_until(lambda h: h.state == State.FAILSAFE, timeout_s=5.0)
    active.measure("failsafe_after_corrupt_frames_s", took, max=limit, unit="s")


def test_a_jammed_fin_is_reported_not_following(active: Hil) -> None:
    jam_deg = 10.0  # away from the trim
    active.inject("fin.stern", "jammed", jam_deg)
    # the fin travels at its rate limit to the jam, then FS_FOLLOW_N periods more than 3° off
    travel_s = math.radians(jam_deg) / active.cfg.vehicle.fins["stern"].rate_limit_rad_s
    limit = travel_s + (P.follow_periods + 2) * active.cfg.period_s
    took = active.run_until(lambda h: bool(h.faults >> FaultBit.FIN_NOT_FOLLOWING & 1),
                            timeout_s=2 * limit)
    active.measure("fin_not_following_after_jam_s", took, max=limit, unit="s")
    active.measure("state_with_jammed_fin", active.state.name, equals="ACTIVE")


def test_a_sensor_back_clears_the_bit_and_rearming_resumes(active: Hil) -> None:
    active.inject("sensor.depth_rate", "off")
    active.run_until(lambda h: h.state == State.FAILSAFE, timeout_s=5.0)
    active.clear("sensor.depth_rate")
    cleared = active.run_until(lambda h: not h.faults >> FaultBit.SENSOR_STALE & 1, timeout_s=2.0)
    active.measure("sensor_stale_cleared_after_s", cleared, max=1.0, unit="s")
    active.measure("state_before_rearm", active.state.name, equals="FAILSAFE")
    active.arm()
    took = active.run_until(lambda h: h.state == State.ACTIVE, timeout_s=1.0)
    active.measure("active_after_rearm_s", took, max=1.0, unit="s")


def test_a_firmware_reset_comes_back_in_standby_and_rearms(active: Hil) -> None:
    active.inject("firmware", "reset")  # an NMT reset-node frame at the next period
    took = active.run_until(lambda h: h.state == State.STANDBY, timeout_s=1.0)
    active.measure("standby_after_reset_s", took, max=2 * active.cfg.period_s, unit="s")
    active.arm()
    took = active.run_until(lambda h: h.state == State.ACTIVE, timeout_s=1.0)
    active.measure("active_after_rearm_s", took, max=1.0, unit="s")
