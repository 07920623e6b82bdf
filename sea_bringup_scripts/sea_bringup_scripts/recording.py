"""What the recorder (:mod:`sea_bringup_scripts.recorder_node`) records, free of rclpy.

Its default topics and the name of its MCAP metadata record, read by ``sea run``'s plan and
by the analysis without the recorder's ROS imports.
"""

#: Topics the recorder subscribes to by default: relative names (they follow the node's
#: namespace) but ``/diagnostics``, absolute as every node publishes it (the ecosystem's
#: aggregators read it there), and ``/clock``, absolute like the ROS time source's (remapped
#: with it for a namespaced lockstep arm: :func:`sea_bringup_scripts.plan.plan_run`).
DEFAULT_TOPICS = [
    "joint_states",
    "reference",
    "torque_command",
    "estimates",
    "/diagnostics",
    "/clock",
]

#: Name of the MCAP metadata record holding the per-topic counts.
METADATA_NAME = "sea_recorder"
