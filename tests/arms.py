"""Arms shared by the tests besides the paper's (``SeaParams()``): one and three links."""

from __future__ import annotations

from sea_plant import SeaParams

#: A single SEA link (point mass at mid-length).
ONE_LINK = SeaParams(
    link_mass=[1.2],
    link_length=[0.4],
    link_com=[0.2],
    spring_stiffness=[25.0],
    motor_inertia=[0.01],
)
#: Three links with inertias about their centres of mass.
THREE_LINK = SeaParams(
    link_mass=[2.0, 1.5, 0.8],
    link_length=[0.3, 0.25, 0.2],
    link_com=[0.15, 0.1, 0.12],
    link_inertia=[0.01, 0.005, 0.002],
    spring_stiffness=[50.0, 40.0, 20.0],
    motor_inertia=[0.02, 0.015, 0.01],
)
