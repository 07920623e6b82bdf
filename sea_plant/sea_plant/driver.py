"""Driver skeleton: ``plant_node``'s ROS contract in front of real SEA hardware.

The ROS side is complete and the same code as ``plant_node``'s
(:class:`~sea_plant.actuator_node.ActuatorNode`): topics and QoS, joint names, stamps on
absolute 1/dt deadlines, the lifecycle with ``autostart``, the torque path (validation,
brake, command watchdog and safe torque, limits), diagnostics. The device I/O sits behind
:class:`Transport`; a driver for new hardware is a subclass of it and a ``main``::

    import sys

    import my_bus  # the device's own library (an example)
    import numpy as np
    from sea_plant.driver import Measurement, Transport, run_driver
    from sea_plant.param_table import ParamDecl

    DEVICE_DECLS = [
        ParamDecl("spring_stiffness", [40.0, 30.0], "K_i", unit="N m/rad", lo=0.0, lo_open=True),
        ParamDecl("can_interface", "can0", "SocketCAN interface of the drives"),
    ]


    class MyTransport(Transport):
        @classmethod
        def from_parameters(cls, declare):
            # The device's own ROS parameters, declared and validated by the node (exit 2).
            values = declare(DEVICE_DECLS)
            return cls(values["spring_stiffness"], values["can_interface"])

        def __init__(self, stiffness, interface):
            self.spring_stiffness = np.asarray(stiffness)  # K, N m/rad; N = its length
            self.interface = interface

        def open(self, dt):  # configure: connect; the drives' cycle is dt (s)
            self.bus = my_bus.connect(self.interface, cycle_s=dt)

        def close(self):  # cleanup, shutdown
            self.bus.disconnect()

        def read(self):  # each period: the state now, rad and rad/s
            return Measurement(*self.bus.read_encoders())  # q, qd, theta, thetad

        def write(self, torque):  # each period while active: N m per motor, held one period
            self.bus.set_torques(torque)

        def brake(self):  # each period while no torque may be applied
            self.bus.engage_brakes()


    if __name__ == "__main__":
        sys.exit(run_driver(MyTransport))

Run the skeleton with its loopback device (:class:`LoopbackTransport`, the simulated arm)
with ``ros2 run sea_plant driver_node [--ros-args --params-file paper.yaml -r
__node:=plant_node]`` or ``python -m sea_plant.driver``; the remap gives it plant_node's
name, so that a config's ``plant_node:`` section and a manager that drives ``plant_node``
find it.
"""

from __future__ import annotations

import sys
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
from rclpy.executors import Executor

from sea_plant.actuator_node import ActuatorNode
from sea_plant.model import SeaModel
from sea_plant.node_params import actuator_decls, sim_decls
from sea_plant.param_table import ParamDecl
from sea_plant.params import PHYSICS_DECLS, params_from_values
from sea_plant.ros_common import make_executor, run_node
from sea_plant.ros_params import declare_all, parse_help
from sea_plant.safety import array_error
from sea_plant.validation import check_vector

NODE_NAME = "driver_node"

#: ``declare(decls) -> {name: validated value}``: declares ROS parameters on the node.
Declare = Callable[[Sequence[ParamDecl]], dict[str, object]]


class Measurement(NamedTuple):
    """The measured state of an N-joint SEA arm at one instant, SI units.

    Attributes
    ----------
    q, qd : ndarray, shape (N,)
        Link angles (rad) and velocities (rad/s), the paper's ``q`` and ``q'``.
    theta, thetad : ndarray, shape (N,)
        Motor angles (rad) and velocities (rad/s) reflected to the joint side, ``theta`` and
        ``theta'``; the spring of joint i is deflected by ``theta_i - q_i``.
    """

    q: np.ndarray
    qd: np.ndarray
    theta: np.ndarray
    thetad: np.ndarray


def measurement_error(x: Measurement, n: int) -> str | None:
    """Why a measurement is unusable (each of its arrays N finite values), or None."""
    for name, values in zip(Measurement._fields, x, strict=True):
        reason = array_error(values, n, name)
        if reason is not None:
            return reason
    return None


class Transport(ABC):
    """The device I/O of a driver: the only part a user writes (see the module docstring).

    Signs and units are the contract's (``docs/driver_interface.md``): angles rad, velocities
    rad/s, torques N m, positive the same way for a link, its motor and its torque.

    The driver node calls, all from its one thread:

    - :meth:`from_parameters` at construction (a bad value exits 2 before anything opens);
    - :meth:`open` at configure (an exception fails the transition, logged), :meth:`close`
      at cleanup and at shutdown from a configured state;
    - each period, from the first activation until cleanup: :meth:`read`, then either
      :meth:`write` (active, a command applied) or :meth:`brake` (inactive, or no valid
      command yet since the activation); :meth:`brake` also at once on deactivate.

    Attributes
    ----------
    spring_stiffness : ndarray, shape (N,)
        ``K``, N m/rad per joint, set by the constructor: N is its length, and the node
        publishes the spring torques ``K (theta - q)`` as the links' efforts.
    """

    spring_stiffness: np.ndarray

    @classmethod
    def from_parameters(cls, declare: Declare) -> Transport:
        """Build the transport from its own ROS parameters; default: none, ``cls()``.

        Parameters
        ----------
        declare : callable
            ``declare(decls)`` declares :class:`~sea_plant.param_table.ParamDecl` entries on the
            node and returns their validated values by name (raises ParameterError); it may be
            called several times, e.g. to size the defaults of later ones.
        """
        return cls()

    @abstractmethod
    def open(self, dt: float) -> None:
        """Connect to the device; it will be read and written every ``dt`` s."""

    @abstractmethod
    def close(self) -> None:
        """Disconnect (after :meth:`brake`: no torque is left applied)."""

    @abstractmethod
    def read(self) -> Measurement:
        """The state measured now (rad, rad/s). Non-finite or missized: not published."""

    @abstractmethod
    def write(self, torque: np.ndarray) -> None:
        """Apply ``torque`` (N m per motor, finite, within the limits) until the next call."""

    @abstractmethod
    def brake(self) -> None:
        """No motor torque, the arm held (holding brake engaged, or drives disabled)."""


class LoopbackTransport(Transport):
    """A simulated device: the plant's model and integrator, stepped once per period.

    :meth:`write` integrates one period with the torque held (zero-order hold), :meth:`brake`
    locks the arm where it is (:meth:`~sea_plant.SeaModel.at_rest`); :meth:`read` returns the
    state reached. So the torque written at ``t_k`` shows in the state read at ``t_{k+1}``,
    as on hardware (``plant_node`` instead applies the command that answers ``t_{k-1}`` over
    the period that ends at ``t_k``: the driver adds the one period a real device takes).

    Parameters
    ----------
    model : SeaModel
        The arm.
    q0 : array_like, shape (N,)
        Link angles at each open, rad; the arm starts at rest at ``held_state(q0)``.
    substeps : int
        RK4 steps per period.
    """

    @classmethod
    def from_parameters(cls, declare: Declare) -> LoopbackTransport:
        """The plant's parameters: physics, ``initial_position``, ``substeps``."""
        model = SeaModel(params_from_values(declare(list(PHYSICS_DECLS.values()))))
        sim = declare(sim_decls(model.n))
        q0 = check_vector("initial_position", sim["initial_position"], model.n)
        return cls(model, q0, sim["substeps"])

    def __init__(self, model: SeaModel, q0: Sequence[float], substeps: int = 1) -> None:
        self.model = model
        self.spring_stiffness = np.asarray(model.K, dtype=float)
        self.q0 = np.asarray(q0, dtype=float)
        self.substeps = substeps
        self._integrator = None
        self._x = model.held_state(self.q0)

    def open(self, dt: float) -> None:
        """Build the integrator for ``dt`` (compiled now, not in the loop); the arm at ``q0``."""
        self._integrator = self.model.integrator(dt, self.substeps)
        self._x = self.model.held_state(self.q0)
        self._integrator.step(self._x, np.zeros(self.model.n))

    def close(self) -> None:
        """Drop the integrator."""
        self._integrator = None

    def read(self) -> Measurement:
        """The simulated state now."""
        return Measurement(*self.model.split(self._x))

    def write(self, torque: np.ndarray) -> None:
        """Integrate one period with ``torque`` (N m) held."""
        self._x = self._integrator.step(self._x, torque)

    def brake(self) -> None:
        """Lock links and motors where they are."""
        self._x = self.model.at_rest(self._x)


class DriverNode(ActuatorNode):
    """``plant_node``'s contract in front of a :class:`Transport` (realtime only).

    Topics, QoS, names, diagnostics, lifecycle and ``autostart``: as
    :class:`~sea_plant.plant_node.PlantNode` in realtime mode (:mod:`sea_plant.actuator_node`).
    Each period, at deadline ``t_k``: read the device, publish ``joint_states`` for ``t_k``
    (effort = ``[K (theta - q)``, the torque written at ``t_{k-1}]``, which acted over the
    period that ended now), then write ``limiter.apply(watchdog.command(t_k, u_latest))``, or
    brake while inactive or before the first valid command of an activation. A measurement
    that is not ``2 N`` finite values per array is not published (logged at most once per
    second, counted as ``bad_measurements`` in the log line); the controller then goes
    silent and the command watchdog brings the torque to ``safe_torque``.

    Parameters (ROS, read-only): the transport's (:meth:`Transport.from_parameters`; for
    :class:`LoopbackTransport` the plant's physics, ``initial_position``, ``substeps``), then
    :func:`~sea_plant.node_params.actuator_decls`: ``sample_period``, ``min_subscribers``,
    ``stats_output``, ``torque_limit``, ``torque_rate_limit``, ``command_timeout``,
    ``safe_torque``, ``autostart`` (as for plant_node).

    Parameters
    ----------
    transport_class : type of Transport
        The device; built from its parameters at construction.
    """

    def __init__(self, transport_class: type[Transport], **kwargs: object) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.transport = transport_class.from_parameters(lambda decls: declare_all(self, decls))
        n = int(np.size(self.transport.spring_stiffness))
        self._declare_actuator(n, "realtime")
        self._opened = False
        #: Measurements not published (not finite, or of the wrong size).
        self.bad_measurements = 0
        self._summary = f"{type(self.transport).__name__}, {n} joints, dt = {self.dt:g} s"

    def spin(self, executor: Executor) -> None:
        """Run the node in ``executor`` until stopped, the context shuts down, or ``shutdown``."""
        executor.add_node(self)
        try:
            self._log_start()
            self._autostart()
            self._spin_realtime(executor)
        finally:
            self._cleanup_device()  # a stop by signal leaves no torque applied either

    # -- the device -----------------------------------------------------------------------------
    def _configure_device(self) -> None:
        self.transport.open(self.dt)
        self._opened = True
        self.transport.brake()  # no torque until active and commanded

    def _cleanup_device(self) -> None:
        if self._opened:
            self.transport.brake()
            self.transport.close()
            self._opened = False

    def _on_deactivated(self) -> None:
        self.transport.brake()

    def _brake_device(self) -> None:
        self.transport.brake()

    def _start_tick(self) -> None:
        self._exchange()

    def _tick(self) -> None:
        self.steps += 1
        self._exchange()

    def _exchange(self) -> None:
        """Read and publish the state ``t_k``, then apply the torque of the next period."""
        applied = self._gate.applied  # written at t_{k-1}, acted until now
        x = self.transport.read()
        reason = measurement_error(x, self.n)
        if reason is None:
            spring = self.transport.spring_stiffness * (np.asarray(x.theta) - np.asarray(x.q))
            self._publish_joint_state(x.q, x.qd, x.theta, x.thetad, spring, applied)
        else:
            self.bad_measurements += 1
            self.throttled.error(
                "measurement",
                f"measurement not published: {reason} ({self.bad_measurements} so far)",
            )
        torque = self._applied_torque()
        if self._gate.braked:
            self.transport.brake()
        else:
            self.transport.write(torque)


def driver_decls(transport_class: type[Transport]) -> list[ParamDecl]:
    """Every parameter a driver node of ``transport_class`` declares, with its defaults."""
    decls: list[ParamDecl] = []

    def record(batch: Sequence[ParamDecl]) -> dict[str, object]:
        decls.extend(batch)
        return {d.name: d.default for d in batch}

    transport = transport_class.from_parameters(record)
    return decls + actuator_decls(int(np.size(transport.spring_stiffness)))


def run_driver(transport_class: type[Transport], args: Sequence[str] | None = None) -> int:
    """Entry point of a driver: answer ``--help``, run the node until stopped; the exit code.

    Parameters
    ----------
    transport_class : type of Transport
        The device.
    args : sequence of str, optional
        The command line (program name first); ``sys.argv`` if None.

    Returns
    -------
    int
        0 after a stop (SIGINT, SIGTERM, lifecycle ``shutdown``), 2 for a bad parameter.
    """
    parse_help(
        NODE_NAME,
        f"SEA driver node ({transport_class.__name__}): publish joint_states at "
        "1/sample_period, apply torque_command to the device.",
        driver_decls(transport_class),
        args,
    )
    return run_node(
        NODE_NAME,
        lambda: DriverNode(transport_class),
        lambda node: node.spin(make_executor()),
        args,
    )


def main(args: list[str] | None = None) -> int:
    """Entry point of ``driver_node``: the skeleton with its loopback (simulated) device."""
    return run_driver(LoopbackTransport, args)


if __name__ == "__main__":
    sys.exit(main())
