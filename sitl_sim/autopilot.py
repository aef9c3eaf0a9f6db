"""What every autopilot personality (:mod:`sitl_sim.firmware`) shares: MAV_RESULT and MAV_SEVERITY
values, the STATUSTEXT sentence, a decoded offboard setpoint, and the command a setpoint becomes.

Kept free of pymavlink; times are simulated seconds since boot, frames ENU/FLU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitl_sim.plant import ActuatorCommand, ActuatorMode, VehicleState

# MAV_RESULT values (kept here so this module stays free of pymavlink)
RESULT_ACCEPTED = 0
RESULT_TEMPORARILY_REJECTED = 1
RESULT_DENIED = 2
RESULT_UNSUPPORTED = 3
RESULT_FAILED = 4

# MAV_SEVERITY
SEV_CRITICAL = 2
SEV_WARNING = 4
SEV_NOTICE = 5
SEV_INFO = 6

FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2 that forces (PX4 and ArduPilot)


@dataclass
class StatusEvent:
    """A sentence for STATUSTEXT (≤ 50 characters) with its MAV_SEVERITY."""

    text: str
    severity: int = SEV_INFO


@dataclass
class OffboardSetpoint:
    """A decoded offboard setpoint in ENU/FLU.

    kind 'attitude' (SET_ATTITUDE_TARGET): thrust normalised 0..1 or None (ignored), attitude
    quaternion FLU->ENU or None, body rates FLU [rad/s] or None.
    kind 'actuator' (SET_ACTUATOR_CONTROL_TARGET group 0): torque normalised -1..1 (FLU), thrust 0..1.
    kind 'hold': a well-formed setpoint that tells the firmware to stop taking setpoints and hold
    (ArduCopter's answer to type_mask combinations it does not fly).
    ``climb_rate`` [m/s, up]: where the firmware reads the thrust field as a climb rate (ArduCopter
    without GUID_OPTIONS bit 3); then ``thrust`` is None.
    ``stamp_ms`` is the sender's time_boot_ms (lockstep matches it to the step).
    """

    kind: str
    stamp_ms: int
    thrust: float | None = None
    attitude: np.ndarray | None = None
    rates: np.ndarray | None = None
    torque: np.ndarray | None = None
    climb_rate: float | None = None


def setpoint_command(sp: OffboardSetpoint, thrust: float, state: VehicleState) -> ActuatorCommand:
    """An attitude-kind setpoint with ``thrust`` [N] as the plant's command: its attitude, else its body
    rates, else the present attitude."""
    if sp.attitude is not None:
        return ActuatorCommand(ActuatorMode.ATTITUDE, thrust=thrust, attitude=sp.attitude)
    if sp.rates is not None:
        return ActuatorCommand(ActuatorMode.RATES, thrust=thrust, rates=sp.rates)
    return ActuatorCommand(ActuatorMode.ATTITUDE, thrust=thrust, attitude=state.quaternion.copy())

