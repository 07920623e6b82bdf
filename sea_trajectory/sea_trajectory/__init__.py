"""Reference trajectories for the SEA arm (numpy core; the ROS node lives in its own module)."""

from sea_trajectory.profiles import (
    MAX_ORDER,
    PAPER_Q0_RAD,
    PAPER_QF_RAD,
    PROFILE_KINDS,
    NonicProfile,
    Profile,
    QuinticProfile,
    SepticProfile,
    TrapezoidalProfile,
    make_profile,
)

__all__ = [
    "MAX_ORDER",
    "PAPER_Q0_RAD",
    "PAPER_QF_RAD",
    "PROFILE_KINDS",
    "NonicProfile",
    "Profile",
    "QuinticProfile",
    "SepticProfile",
    "TrapezoidalProfile",
    "make_profile",
]
