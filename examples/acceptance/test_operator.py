"""The operator failsafes and the OP_CMD/OP_PARAM checks, at the MAVLink level: lost pilot input
and a lost ground station hold the course, a parameter out of range is refused, one in range
reaches the fin controller, a command beyond the envelope is clamped."""

from __future__ import annotations

import math

from finhil.firmware_sim.app import FaultBit
from finhil.tools.testing import Hil

PILOT_TIMEOUT_S = 3.0  # FS_PILOT_TIMEOUT's default
GCS_TIMEOUT_S = 5.0  # FS_GCS_TIMEOUT's default
LIM_RATE_DPS = 3.0  # LIM_RATE's default


def test_lost_pilot_input_holds_within_fs_pilot_timeout(active: Hil) -> None:
    active.setpoint(math.radians(0.3), 0.0)
    active.run_for(2.0)
    active.operator(input=False)
    took = active.run_until(lambda h: bool(h.faults >> FaultBit.OPERATOR_LOST & 1),
                            timeout_s=2 * PILOT_TIMEOUT_S + 1.0)
    # the last input was up to a second (the joystick's repeat) before input stopped
    active.measure("operator_lost_after_input_stops_s", took,
                   min=PILOT_TIMEOUT_S - 1.0, max=PILOT_TIMEOUT_S + 0.5,
                   unit="s")


def test_a_lost_ground_station_holds_within_fs_gcs_timeout(active: Hil) -> None:
    active.run_for(2.0)
    active.operator(heartbeat=False)  # the pilot's input goes on: only the heartbeat stops
    took = active.run_until(lambda h: bool(h.faults >> FaultBit.OPERATOR_LOST & 1),
                            timeout_s=2 * GCS_TIMEOUT_S + 1.0)
    # the last heartbeat was up to a second before they stopped
    active.measure("operator_lost_after_heartbeats_stop_s", took,
                   min=GCS_TIMEOUT_S - 1.0, max=GCS_TIMEOUT_S + 0.5,
                   unit="s")


def test_a_parameter_out_of_range_is_refused(active: Hil) -> None:
    before = active.param("FS_SENS_TMO")
    active.set_param("FS_SENS_TMO", 500)  # range 1…50
    active.run_for(0.5)
    active.measure("FS_SENS_TMO_after_refused_set", active.param("FS_SENS_TMO"), equals=before)


def test_a_parameter_in_range_changes_the_reaction(active: Hil) -> None:
    active.set_param("FS_SENS_TMO", 20)
    active.run_for(0.5)
    active.measure("FS_SENS_TMO_after_set", active.param("FS_SENS_TMO"), equals=20.0)
    active.inject("sensor.depth_rate", "off")
    period = active.cfg.period_s
    took = active.run_until(lambda h: h.state.name == "FAILSAFE", timeout_s=5.0)
    active.measure("failsafe_after_sensor_off_s", took, min=(20 - 1) * period,
                   max=(20 + 2) * period, unit="s")


def test_a_command_beyond_the_envelope_is_clamped(active: Hil) -> None:
    active.setpoint(math.radians(10 * LIM_RATE_DPS), 0.0)
    active.run_for(1.0)
    lsb = active.cfg.image.raw["io"]["outputs"][0]["lsb"]
    sent = active.signal("OP_CMD.Cmd0") * lsb  # counts → rad/s (the image's io table)
    limit = math.radians(LIM_RATE_DPS)
    active.measure("op_cmd_bearing_rate_rad_s", sent, max=limit + lsb, unit="rad/s")
