"""The driver skeleton (sea_plant.driver): its loopback device, its parameters, a user's driver.

What driver_node shares with plant_node (topics, torque path, watchdog, limits, lifecycle) is
tested against both executables in test_plant_node.py and test_lifecycle_plant.py. Here: the
loopback transport against the offline integrator (no ROS), the parameter list, ``--help``, and
a user's Transport subclass run through ``run_driver`` as a process (its own parameter, and
measurements it cannot make, which are not published).
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from ros_helpers import (
    assert_exits_naming_parameter,
    node_processes,
    rclpy_context,
    ros_domain,
    ros_env,
)
from test_lifecycle_plant import LifecycleClient
from test_plant_node import DT, DT_NS, HOLD_TIMEOUT, RUN_TIMEOUT_S, PlantClient, state_arrays

from sea_plant import SeaModel, SeaParams, ZohIntegrator
from sea_plant.driver import LoopbackTransport, Measurement, driver_decls, measurement_error
from sea_plant.plant_node import MODE_DECL, fault_decls, plant_decls

# Fixtures of ros_helpers, imported to be found by name (node_processes needs the other two).
__all__ = ["node_processes", "ros_domain", "ros_env"]

#: A user's driver: the loopback device with parameters of its own: ``bad_every`` makes every
#: bad_every-th measurement unusable (a NaN link angle), ``open_error`` makes open fail.
FLAKY_DRIVER = """
import sys

import numpy as np

from sea_plant.driver import LoopbackTransport, run_driver
from sea_plant.param_table import ParamDecl


class FlakyTransport(LoopbackTransport):
    @classmethod
    def from_parameters(cls, declare):
        transport = super().from_parameters(declare)
        values = declare([
            ParamDecl("bad_every", 10, "every n-th measurement is NaN", lo=1, hi=1000),
            ParamDecl("open_error", "", "open raises OSError with this text if not empty"),
        ])
        transport.bad_every, transport.open_error = values["bad_every"], values["open_error"]
        transport.reads = 0
        return transport

    def open(self, dt):
        if self.open_error:
            raise OSError(self.open_error)
        super().open(dt)

    def read(self):
        x = super().read()
        self.reads += 1
        if self.reads % self.bad_every == 0:
            return x._replace(q=np.full_like(x.q, np.nan))
        return x


sys.exit(run_driver(FlakyTransport, sys.argv))
"""


@pytest.fixture
def model() -> SeaModel:
    return SeaModel(SeaParams())


def test_loopback_device_integrates_each_written_torque_over_one_period(model, rng):
    q0 = rng.uniform(-1.0, 1.0, model.n)
    substeps = int(rng.integers(1, 4))
    device = LoopbackTransport(model, q0, substeps)
    device.open(DT)
    integrator = ZohIntegrator(model.dynamics, DT, substeps)
    x = model.held_state(q0)
    for _ in range(200):
        np.testing.assert_allclose(np.concatenate(device.read()), x, rtol=0, atol=1e-12)
        if rng.uniform() < 0.1:  # the brake: locked where it is, at rest
            device.brake()
            x = model.at_rest(x)
        else:
            u = model.gravity(x[: model.n]) + rng.normal(0.0, 1.0, model.n)
            device.write(u)
            x = integrator.step(x, u)
    braked = device.read()
    device.brake()
    for _ in range(3):  # the brake holds: nothing moves until the next write
        device.brake()
        np.testing.assert_array_equal(np.concatenate(device.read()), model.at_rest(x))
    np.testing.assert_array_equal(device.read().q, braked.q)
    device.close()
    device.open(DT)  # each open starts at the held initial state
    np.testing.assert_array_equal(np.concatenate(device.read()), model.held_state(q0))


def test_measurement_error_names_the_unusable_array(rng):
    n = 3
    good = Measurement(*(rng.normal(size=n) for _ in range(4)))
    assert measurement_error(good, n) is None
    for i, field in enumerate(Measurement._fields):
        bad = list(good)
        bad[i] = np.append(good[i], 0.0)
        assert field in measurement_error(Measurement(*bad), n)
        bad[i] = np.where(np.arange(n) == rng.integers(n), np.nan, good[i])
        assert field in measurement_error(Measurement(*bad), n)


def test_loopback_driver_declares_the_plant_parameters_but_mode_and_faults():
    driver = [(d.name, d.default) for d in driver_decls(LoopbackTransport)]
    simulation_only = {MODE_DECL.name, *(d.name for d in fault_decls())}
    plant = [(d.name, d.default) for d in plant_decls() if d.name not in simulation_only]
    assert driver == plant


def test_driver_help_exits_0_without_ros_and_lists_parameters(node_processes):
    # An invalid domain id makes rclpy.init fail: --help must answer before it.
    driver = node_processes.start_argv(
        [sys.executable, "-m", "sea_plant.driver", "--help"],
        name="help",
        env={"ROS_DOMAIN_ID": "none"},
    )
    assert driver.popen.wait(timeout=RUN_TIMEOUT_S) == 0, driver.output()
    usage = driver.stdout_path.read_text()
    assert usage.startswith("usage: driver_node")
    for decl in driver_decls(LoopbackTransport):
        assert decl.name in usage


def test_user_transport_parameter_is_validated(node_processes):
    driver = node_processes.start_argv(
        [sys.executable, "-c", FLAKY_DRIVER, "--ros-args", "-p", "bad_every:=0"], name="flaky"
    )
    assert_exits_naming_parameter(driver, "bad_every", RUN_TIMEOUT_S)


def test_user_transport_unusable_measurements_are_not_published(node_processes, model):
    every, wanted = 7, 300
    u = model.gravity(np.zeros(model.n))
    with rclpy_context() as context:
        client = PlantClient(context)
        driver = node_processes.start_argv(
            [sys.executable, "-c", FLAKY_DRIVER, "--ros-args", "-p", f"bad_every:={every}"]
            + ["-p", "min_subscribers:=1", *HOLD_TIMEOUT],
            name="flaky",
        )
        client.wait_ready(driver)
        client.send(u)
        client.wait(lambda: len(client.states) > wanted, driver)
        assert driver.stop() == 0, driver.output()
        client.close()

    # The clock starts once the test's subscription matched (min_subscribers): t_0 is the
    # first state. Read m (m = 1, 2, ...) is the state of step k = m - 1: every `every`-th
    # one is missing, and only those.
    k = (np.array(sorted(client.states)) - min(client.states)) // DT_NS
    missing = set(range(int(k[-1]))) - set(k.tolist())
    assert missing == {m for m in range(int(k[-1])) if m % every == every - 1}
    assert len(missing) >= wanted // every
    for msg in client.states.values():
        x, effort = state_arrays(msg, model.n)
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(effort))
    assert "measurement not published: q has non-finite values" in driver.output()


def test_device_that_cannot_open_fails_configure(node_processes):
    argv = [sys.executable, "-c", FLAKY_DRIVER, "--ros-args", "-p", "open_error:=no such bus"]
    # Managed: the transition fails, the node stays unconfigured and can still be shut down.
    with rclpy_context() as context:
        client = LifecycleClient(context, "driver_node")
        driver = node_processes.start_argv([*argv, "-p", "autostart:=false"], name="managed")
        assert client.state(driver) == "unconfigured"
        assert not client.transition("configure", driver)
        assert client.state(driver) == "unconfigured"
        assert client.transition("shutdown", driver)
        assert driver.popen.wait(timeout=RUN_TIMEOUT_S) == 0, driver.output()
        client.close()
    assert "configure failed: OSError: no such bus" in driver.output()
    # Autostart: the process stops with the error.
    started = node_processes.start_argv(argv, name="autostart")
    assert started.popen.wait(timeout=RUN_TIMEOUT_S) == 1
    assert "configure failed: OSError: no such bus" in started.output()
