"""The closed-loop laws and profile specs, which live in :mod:`synchro_sim.laws`.

They are pure physics-side code, so ``synchro-sim run`` and ``sweep`` take the same spec
strings as campaigns; this module keeps ``synchro_controller.laws`` importable.
"""
from synchro_sim.laws import (
    CLOSED_LOOP_KINDS,
    OPEN_LOOP_KINDS,
    ChamferLimitProfile,
    Profile,
    SleevePIProfile,
    SlipScheduledProfile,
    make_profile,
    profile_spec_string,
)

__all__ = ["SlipScheduledProfile", "ChamferLimitProfile", "SleevePIProfile", "CLOSED_LOOP_KINDS",
           "OPEN_LOOP_KINDS", "make_profile", "profile_spec_string", "Profile"]
