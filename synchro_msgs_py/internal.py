"""Field order of the ``internal`` topic (``std_msgs/Float64MultiArray``) and of ``internal_named``.

``data[i]`` is the quantity :data:`INTERNAL_FIELDS` ``[i]``; the same names are
sent comma-separated in ``layout.dim[0].label`` so a recording explains itself.
The order is fixed: the scalar quantities first, then one Lagrange multiplier
slot per entry of ``synchro_sim.CONSTRAINTS`` (0.0 while that constraint is
inactive), then the cone's thermal state (:data:`THERMAL_FIELDS`, appended so
that every earlier index is unchanged). Flags are 0.0 / 1.0; the phase is its
wire code.
"""
from __future__ import annotations

from synchro_sim import CONSTRAINTS

#: (field, unit, meaning) of the scalar part, in wire order.
_SCALARS: tuple[tuple[str, str, str], ...] = (
    ("cone_torque", "N m", "torque the cone passes from the sleeve to the ring (film or dry friction)"),
    ("cone_normal_force", "N", "normal force on the cone surface"),
    ("chamfer_force", "N", "axial force on the chamfers in contact (blocker, then engaging teeth); 0 when none"),
    ("spline_torque", "N m", "torque on the ring's index stop (multiplier of constraint index)"),
    ("drive_torque", "N m", "torque the shaft drive applies to keep the sleeve on its prescribed rotation"),
    ("slip", "rad/s", "slip speed omega_s - omega_g"),
    ("friction_power", "W", "power dissipated by friction (cone, chamfers, sliding)"),
    ("shift_force_applied", "N", "shift force the model used this tick (after refusal/clamping/watchdog)"),
    ("phase_code", "-", "current phase as its wire code (PHASE_CODES)"),
    ("phase_start", "s", "simulation time the current phase began"),
    ("synchronized", "0/1", "1 once the slip has reached zero"),
    ("engaged", "0/1", "1 once the sleeve is fully engaged"),
)

#: Multiplier field name of each constraint, in synchro_sim.CONSTRAINTS order.
LAMBDA_FIELDS: tuple[str, ...] = tuple(f"lambda_{name}" for name in CONSTRAINTS)

#: (field, unit, meaning) of the cone's thermal state, after the multipliers (docs/model.md, section 11).
_THERMAL: tuple[tuple[str, str, str], ...] = (
    ("cone_friction_work", "J", "heat generated at the cone so far in this shift (viscous, mixed and dry cone friction)"),
    ("cone_temperature", "K", "bulk temperature of the ring's cone above the sump oil (cone_temperature_start + lumped rise)"),
)
THERMAL_FIELDS: tuple[str, ...] = tuple(f for f, _u, _m in _THERMAL)

#: Every field, in wire order.
INTERNAL_FIELDS: tuple[str, ...] = tuple(f for f, _u, _m in _SCALARS) + LAMBDA_FIELDS + THERMAL_FIELDS
#: Units, parallel to INTERNAL_FIELDS (a multiplier is a force in N or a torque in N m).
INTERNAL_UNITS: tuple[str, ...] = (tuple(u for _f, u, _m in _SCALARS) + ("N or N m",) * len(LAMBDA_FIELDS)
                                   + tuple(u for _f, u, _m in _THERMAL))
#: Meaning, parallel to INTERNAL_FIELDS.
INTERNAL_MEANINGS: tuple[str, ...] = tuple(m for _f, _u, m in _SCALARS) + tuple(
    f"Lagrange multiplier of constraint '{name}' (0 while inactive)" for name in CONSTRAINTS
) + tuple(m for _f, _u, m in _THERMAL)
#: Field name -> index into data.
INTERNAL_INDEX: dict[str, int] = {name: i for i, name in enumerate(INTERNAL_FIELDS)}
#: The text of layout.dim[0].label.
INTERNAL_LABEL: str = ",".join(INTERNAL_FIELDS)
NUM_INTERNAL = len(INTERNAL_FIELDS)

# ---------------------------------------------------------------------------------------------
# The named, stamped copy: topic ``internal_named`` (sensor_msgs/JointState).
#
# ``name`` = INTERNAL_NAMED_FIELDS, ``position`` = their values (velocity and effort empty),
# ``header.stamp`` = the tick's simulation time, ``header.frame_id`` = the run marker, so a
# viewer plots each quantity by name on simulation time. The first NUM_INTERNAL entries are
# the internal vector itself; the one after them is the command as received.

#: The shift-force command the node last received, as sent (see INTERNAL_NAMED_MEANINGS).
SHIFT_FORCE_COMMAND = "shift_force_command"
#: Fields of ``internal_named``, in ``name`` order: INTERNAL_FIELDS, then SHIFT_FORCE_COMMAND.
INTERNAL_NAMED_FIELDS: tuple[str, ...] = INTERNAL_FIELDS + (SHIFT_FORCE_COMMAND,)
#: Units, parallel to INTERNAL_NAMED_FIELDS.
INTERNAL_NAMED_UNITS: tuple[str, ...] = INTERNAL_UNITS + ("N",)
#: Meaning, parallel to INTERNAL_NAMED_FIELDS.
INTERNAL_NAMED_MEANINGS: tuple[str, ...] = INTERNAL_MEANINGS + (
    "newest shift-force command the node had taken when it computed this sample, as sent "
    "(before refusal, clamping and the watchdog: compare shift_force_applied); NaN until the "
    "run's first command",
)
NUM_INTERNAL_NAMED = len(INTERNAL_NAMED_FIELDS)
