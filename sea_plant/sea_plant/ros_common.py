"""The ROS plumbing every node of the suite shares: stamps, QoS, executor, signals, ``main``.

Stamps are integer nanoseconds (:func:`period_ns`, :func:`stamp_msg`, :func:`stamp_ns`), so
that ``t0 + k dt`` is exact. Every topic is RELIABLE and VOLATILE (:func:`reliable_qos`,
:data:`LOOP_PUBLISHER_QOS`). A node's ``main`` is :func:`run_node`: init, build, spin until
SIGINT/SIGTERM (:func:`spin_until_stopped`, :class:`StopRequest`), shut down, exit code.
Its teardown is bounded (:func:`bound_exit`) and frees the node's DDS participant itself
(:func:`release_ros`), not the process exit.
"""

from __future__ import annotations

import faulthandler
import gc
import signal
import sys
import time
from collections.abc import Callable, Sequence

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from sea_plant.ros_params import EXIT_BAD_PARAMETER, RCLError, check_known_parameters
from sea_plant.urdf import ROBOT_NAME
from sea_plant.validation import ParameterError

# Longest wait of one spin_once in spin_until_stopped, s: bounds the reaction to a stop.
_SPIN_TIMEOUT_S = 0.1

#: Bound on a node process's teardown (destroy the node, shut rclpy down, Python's
#: finalisation), wall s: a process still there this long after its teardown began ends
#: itself by SIGALRM (:func:`bound_exit`). Measured: 3-60 ms of teardown on an idle
#: machine, up to about 1 s on a loaded one (docs/safety.md); ``sea run`` gives a shut-down
#: node 5 s to exit by itself.
EXIT_BOUND_S = 3.0


def period_ns(name: str, seconds: float) -> int:
    """A period (s) as integer nanoseconds, so that stamps ``t0 + k dt`` are exact.

    Raises
    ------
    ParameterError
        ``seconds`` is not a whole number of nanoseconds (to 1 ppm).
    """
    ns = round(seconds * 1e9)
    if ns <= 0 or abs(ns - seconds * 1e9) > 1e-6 * seconds * 1e9:
        raise ParameterError(name, seconds, "a whole number of nanoseconds in (0, inf) s")
    return ns


def stamp_msg(ns: int) -> Time:
    """Integer nanoseconds as a builtin_interfaces/Time (``nanosec`` in [0, 1e9))."""
    sec, nanosec = divmod(ns, 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def stamp_ns(stamp: Time) -> int:
    """A builtin_interfaces/Time as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ros_context(domain_id: int | None) -> Context:
    """A new initialised rclpy Context in ``domain_id`` (default: ``ROS_DOMAIN_ID`` or 0).

    rclpy's signal handlers stay off: the caller handles SIGINT and SIGTERM itself (``sea
    run``, ``sea replay``, ``sea check-driver``).
    """
    context = Context()
    # No arguments: with None rcl would read this process's command line, and `sea
    # check-driver -- CMD --ros-args -r __node:=plant_node` renamed the checker's own nodes to
    # plant_node (their parameter services answered for the driver's).
    rclpy.init(
        args=[],
        context=context,
        domain_id=domain_id,
        signal_handler_options=SignalHandlerOptions.NO,
    )
    return context


def make_executor(context: rclpy.context.Context | None = None) -> Executor:
    """A single-threaded executor: rclpy's EventsExecutor if available, else the classic one.

    The EventsExecutor costs less CPU per callback; both run callbacks one at a time in the
    calling thread, so a node's state needs no locking.
    """
    try:
        from rclpy.experimental.events_executor import EventsExecutor
    except ImportError:
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


class ThrottledLogger:
    """A node's log lines for bad input at run time: at most one per site and ``period_s``.

    rclpy's own ``throttle_duration_sec`` finds its call site by inspecting the caller's
    frames on every call, also on those it drops: 0.1-0.9 ms per call (measured), which a node
    getting bad input at 1 kHz cannot spend in each period. Here a dropped line costs a dict
    look-up and a clock read (wall time: the lines of a lockstep run are throttled too).

    Parameters
    ----------
    logger : rclpy logger
        The node's (``node.get_logger()``).
    period_s : float
        Shortest time between two lines of a site, s.
    clock : callable
        Wall time, s (``time.monotonic``).
    """

    def __init__(
        self, logger: object, period_s: float = 1.0, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self._logger = logger
        self._period_s = period_s
        self._clock = clock
        self._last: dict[str, float] = {}

    def _due(self, site: str) -> bool:
        now = self._clock()
        last = self._last.get(site)
        if last is not None and now - last < self._period_s:
            return False
        self._last[site] = now
        return True

    def info(self, site: str, message: str) -> None:
        """Log ``message`` (INFO) unless ``site`` logged less than ``period_s`` ago."""
        if self._due(site):
            self._logger.info(message)

    def warning(self, site: str, message: str) -> None:
        """Log ``message`` (WARN) unless ``site`` logged less than ``period_s`` ago."""
        if self._due(site):
            self._logger.warning(message)

    def error(self, site: str, message: str) -> None:
        """Log ``message`` (ERROR) unless ``site`` logged less than ``period_s`` ago."""
        if self._due(site):
            self._logger.error(message)


class StopRequest:
    """SIGINT and SIGTERM handlers that only note the request, checked by the node's loop.

    rclpy's own handlers chain to Python's, which raises KeyboardInterrupt wherever the main
    thread is, possibly inside a callback, half-way through a step; with these the loop ends
    between two callbacks. Install after ``rclpy.init`` (they replace rclpy's handlers).
    """

    def __init__(self) -> None:
        self.requested = False
        signal.signal(signal.SIGINT, self._handle)
        signal.signal(signal.SIGTERM, self._handle)

    def _handle(self, _signum: int, _frame: object) -> None:
        self.requested = True


def spin_until_stopped(
    executor: Executor,
    context: rclpy.context.Context | None = None,
    done: Callable[[], bool] = lambda: False,
) -> None:
    """Run callbacks until SIGINT, SIGTERM (see :class:`StopRequest`), context shutdown or done.

    A loop of bounded ``spin_once``: the EventsExecutor's ``spin()`` does not return on SIGINT
    (rclpy 7.1), and the stop flag is checked between two waits. ``done()`` is checked there
    too (e.g. a lifecycle node's ``finalized``).
    """
    stop = StopRequest()
    context = context or rclpy.get_default_context()
    while not stop.requested and context.ok() and not done():
        executor.spin_once(timeout_sec=_SPIN_TIMEOUT_S)


def bound_exit(seconds: float = EXIT_BOUND_S) -> None:
    """End the process by SIGALRM ``seconds`` from now, every thread's traceback in its log.

    Armed when a node's teardown begins. A teardown that hangs (a DDS entity's destruction,
    a thread that does not end, Python's finalisation) then ends the process anyway, killed
    by SIGALRM, an ending of its own that says: stopped, then hung in the teardown (``sea
    run`` reports it as that). The kernel's timer and faulthandler's signal handler need
    neither the GIL nor a running interpreter: they act during Python's finalisation too,
    and the traceback (written to stderr, the node's log) shows where it hung.
    """
    faulthandler.register(signal.SIGALRM, file=sys.stderr, all_threads=True, chain=True)
    signal.setitimer(signal.ITIMER_REAL, seconds)


def release_ros() -> None:
    """Free what is left of the process's destroyed nodes now, then shut rclpy down.

    Call with every reference to the nodes dropped. ``destroy_node`` leaves objects that
    hold the rcl node (rclpy's LifecycleNode keeps its state machine), and a node's reference
    cycles, frozen by ``gc.freeze``, are never collected: the last node then outlived Python's
    finalisation, and with it the context's DDS participant (rmw_fastrtps deletes it with the
    last node), which Fast DDS's static destructors deleted in ``exit()``: its threads
    (``dds.ev``, ``dds.udp``, ``dds.shm``, ``dds.asyn``) joined and its shared-memory ports
    removed after faulthandler and Python's signal handling had ended, where nothing bounds
    or shows a hang. Collected here, the participant goes in
    this call.
    """
    gc.unfreeze()
    gc.collect()
    rclpy.try_shutdown()
    # rclpy's shutdown put Python's SIGINT handler back, so a SIGINT from here on (a stop
    # sent while a node exits after its lifecycle shutdown) raised KeyboardInterrupt in the
    # teardown and killed the process (exit -2; 31 of 36 tries 0.2-0.3 s after the
    # shutdown). Ignored, it ends nothing it was not ending anyway (SIG_IGN lasts through
    # Python's finalisation); SIGTERM and the exit bound still end a hang.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_node(
    name: str,
    make_node: Callable[[], Node],
    spin: Callable[[Node], None],
    args: Sequence[str] | None = None,
) -> int:
    """Init rclpy, build the node, spin it until SIGINT/SIGTERM, shut down; the exit code.

    Returns 0 after a clean stop and :data:`EXIT_BAD_PARAMETER` (2) when ``make_node`` raises
    :class:`ParameterError`, whose text (``invalid parameter '<name>': <value> (allowed:
    <range>)``) is logged as one error line, or when the node was given a parameter it does
    not declare (:func:`check_known_parameters`). ``make_node`` may also build a composition
    of nodes run by one ``spin``: an object with ``destroy_node()`` and a ``nodes`` list.

    The teardown that follows the spin is bounded by :data:`EXIT_BOUND_S` (:func:`bound_exit`:
    past it the process ends by SIGALRM) and deletes the DDS participant before Python's
    finalisation (:func:`release_ros`). It is a process's ``main``: the process is to exit
    with its return value (a process still there the bound after the teardown began is
    ended).
    """
    try:
        rclpy.init(args=None if args is None else list(args))
    except RCLError as exc:  # ROS arguments rcl refuses (strip_ros_args checks them first)
        print(f"{name}: invalid ROS arguments: {exc}", file=sys.stderr)
        return EXIT_BAD_PARAMETER
    node = None
    try:
        node = make_node()
        for each in getattr(node, "nodes", (node,)):
            check_known_parameters(each)
        # The start-up objects (modules, types, compiled code: ~10^5) would be traversed by
        # every full collection, a pause of several ms in the 1 kHz loop; frozen, they are not.
        gc.freeze()
        spin(node)
        return 0
    except ParameterError as exc:
        rclpy.logging.get_logger(name).error(str(exc))
        return EXIT_BAD_PARAMETER
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        bound_exit()
        if node is not None:
            node.destroy_node()
        node = each = None  # the last references: release_ros frees the nodes
        release_ros()


def lifecycle_state(node: Node) -> str:
    """Label of a lifecycle node's current state (``unconfigured``, ``inactive``, ...).

    rclpy 7.1 (Jazzy) has no public accessor; its state machine is what ``get_state`` answers
    from.
    """
    return node._state_machine.current_state[1]


def reliable_qos(depth: int) -> QoSProfile:
    """RELIABLE, KEEP_LAST ``depth``, VOLATILE: the QoS of every topic of the suite.

    Only the depth differs between uses: deep on publishers (the recorder must get every
    message, KEEP_LAST never blocks the publisher), shallow on control-path subscriptions
    (act on the newest sample, never on a backlog). Each node states its depths and why.
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


#: QoS of the loop's 1 kHz publishers (joint_states, reference, torque_command): RELIABLE,
#: KEEP_LAST 1000 (1 s at 1 kHz), VOLATILE. KEEP_LAST never blocks the publisher, and a
#: subscriber that stalls for up to a second (the recorder at start-up or under load) still
#: gets every message; a late joiner wants the current sample, not the history.
LOOP_PUBLISHER_QOS = reliable_qos(1000)


#: Topic of every node's diagnostics: absolute, as diagnostic_aggregator and
#: rqt_robot_monitor read it (a namespaced loop still reports there).
DIAGNOSTICS_TOPIC = "/diagnostics"
#: QoS of the diagnostics (~1 Hz): RELIABLE, KEEP_LAST 10.
DIAGNOSTICS_QOS = reliable_qos(10)
#: Period of the diagnostics of the plant, the driver and the trajectory node, wall s.
DIAGNOSTICS_PERIOD_S = 1.0
#: ``hardware_id`` of every status: the arm the nodes serve (the URDF's robot name).
HARDWARE_ID = ROBOT_NAME


def format_value(value: object) -> str:
    """A diagnostics value as text: floats to 6 significant digits, bools ``true``/``false``."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def diagnostic_status(
    node: Node, part: str, level: bytes, message: str, values: dict[str, object]
) -> DiagnosticStatus:
    """One status of ``node`` in the ecosystem's form: named ``<node>: <part>``, with hardware_id.

    ``<node>`` is the node's name qualified by its namespace, without the leading slash
    (``plant_node`` at the root, ``arm1/plant_node`` in ``/arm1``): every arm of a domain
    reports on the one ``/diagnostics``, and a status tells which arm it is of. ``part`` is
    ``loop`` (timing, counts of the node's own work) or ``inputs`` (what it received and
    rejected, limited or timed out on); ``values`` are keyed in the suite's one style,
    snake_case with the unit last (``rate_hz``, ``latency_arrival_to_publish_p50_ms``; counts
    without one).
    """
    return DiagnosticStatus(
        level=level,
        name=f"{node.get_fully_qualified_name().lstrip('/')}: {part}",
        message=message,
        hardware_id=HARDWARE_ID,
        values=[KeyValue(key=k, value=format_value(v)) for k, v in values.items()],
    )
