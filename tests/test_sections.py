"""Each component gets its own section and a scenario is validated once: the common
checks of rcm_drake.core.checks, the blocks built from their own config alone, and
no validation while the assembly builds a loop, but each block's of its own config."""
import pkgutil
import sys

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

import rcm_drake
from rcm_drake.control.inputs import (
    ControllerInputsConfig,
    connect_derived_acceleration,
    servo_acceleration_model,
    wire_controller_inputs,
)
from rcm_drake.core.checks import ScenarioError, integer, sample_period, whole_multiple
from rcm_drake.plant.station import RcmStation, ServoConfig, StationConfig
from rcm_drake.scenario import DIAGRAMS_DIR, Scenario, load_scenario
from rcm_drake.sim.closed_loop import build_closed_loop
from rcm_drake.sim.controller import RcmController


def test_integer_check():
    integer("a.n", 3, 1, 5)
    integer("a.seed", 0)
    for bad in (0, 6, 2.0, True, "3", None):
        with pytest.raises(ScenarioError, match=r"^a\.n = .* allowed: an integer in \[1, 5\]"):
            integer("a.n", bad, 1, 5)
    with pytest.raises(ScenarioError, match=r"^a\.seed = -1 .* allowed: an integer >= 0$"):
        integer("a.seed", -1)
    with pytest.raises(ScenarioError, match=r"an integer in \[1, 5\] \(why\)$"):
        integer("a.n", 9, 1, 5, "(why)")


def test_sample_period_check():
    assert sample_period("period", 1e-3) == 1e-3
    for bad in (0.0, -1e-3, float("nan"), float("inf"), "0.001", True):
        with pytest.raises(ScenarioError, match=r"^period = .* allowed: a finite number > 0 s$"):
            sample_period("period", bad)


def test_whole_multiple_check():
    assert whole_multiple("control_period_s", 0.005, 0.001, "plant.time_step") == 5
    assert whole_multiple("x", 0.0, 0.001, "control_period_s", allow_zero=True) == 0
    for bad in (0.0015, 0.0, -0.002, float("nan")):
        with pytest.raises(ScenarioError, match=r"^control_period_s = .* allowed: a whole "
                                                r"multiple of plant.time_step \(0.001\)$"):
            whole_multiple("control_period_s", bad, 0.001, "plant.time_step")
    with pytest.raises(ScenarioError, match=r"allowed: 0 or a whole multiple of control_period_s"):
        whole_multiple("tracker.latency_s", 0.0025, 0.001, "control_period_s", allow_zero=True)


@pytest.fixture(scope="module")
def station():
    return RcmStation(StationConfig(servo=ServoConfig(kp=2.0e4, kd=250.0)))


def test_the_servo_model_is_the_stations_servo_from_the_inputs_section_alone(station):
    """connect_derived_acceleration takes the section, the period and the station:
    with servo_model: nominal the model's gains are the station's servo's, scaled
    by the section's factor."""
    period = 0.005
    config = ControllerInputsConfig(mode="measured", acceleration="servo", servo_model="nominal",
                                    servo_model_scale=0.5)
    controller = RcmController(Scenario(servo=station.config.servo, control_period_s=period), station)
    builder = DiagramBuilder()
    builder.AddSystem(controller)
    block = connect_derived_acceleration(
        builder, controller, config, period, station,
        robot_state_source=station.GetOutputPort("robot_state"), connect=False)
    n = len(station.q0)
    expected = servo_acceleration_model(n, 0.5 * 2.0e4, 0.5 * 250.0, station.config.plant.time_step, period)
    for name in ("A", "B", "C", "D"):
        np.testing.assert_array_equal(getattr(block, name)(), getattr(expected, name)(), err_msg=name)
    assert block.time_period() == period


def test_wire_controller_inputs_from_its_section(station):
    """ideal: the station's own joint signals, nothing added; measured: the
    measured-joint-signals block at the control period and a derived acceleration."""
    for mode, added in (("ideal", set()), ("measured", {"measured", "acceleration"})):
        own = RcmStation(station.config)  # a System joins one builder only
        builder = DiagramBuilder()
        builder.AddSystem(own)
        controller = builder.AddSystem(RcmController(Scenario(servo=own.config.servo), own))
        systems = wire_controller_inputs(builder, own, controller,
                                         ControllerInputsConfig(mode=mode, acceleration="command"), 0.002)
        assert set(systems) == added
        if mode == "measured":
            assert systems["acceleration"].time_period() == 0.002
            assert systems["measured"].GetInputPort("robot_state").size() == 2 * len(own.q0)


def _validators():
    """(module, name) of every validate_* function of the package's modules."""
    found = []
    for info in pkgutil.walk_packages(rcm_drake.__path__, "rcm_drake."):
        module = sys.modules.get(info.name)
        if module is None:
            continue
        for name, f in vars(module).items():
            if name.startswith("validate_") and callable(f) and getattr(f, "__module__", "") == info.name:
                found.append((module, name, f))
    return found


#: Validators a block calls on the part of a shared section that is its own.
OWN_PART = {"validate_ik_gains": "rcm_drake.control.ik"}


def test_building_a_loop_validates_each_config_only_in_its_own_block(monkeypatch):
    """A loaded scenario is built into a closed loop (real sensor, tare, filter,
    measured inputs): no validation comes from the assembly (rcm_drake.sim) or from
    a block of another component; each call is a block's check of its own config."""
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa_noisy.yaml",
                      ["controller_inputs.mode=measured", "duration_s=0.5"])
    validators = _validators()
    assert len(validators) > 15
    names = {name for _, name, _ in validators}
    calls = []

    def wrap(name, f):
        def checked(*args, **kwargs):
            frame, outer = sys._getframe(1), []
            while frame is not None:
                outer.append(frame.f_code.co_name)
                frame = frame.f_back
            if not any(n in names for n in outer):  # not a part of another validator's check
                calls.append((name, sys._getframe(1).f_globals["__name__"], f.__module__))
            return f(*args, **kwargs)
        return checked

    for module in list(sys.modules.values()):
        if getattr(module, "__name__", "").startswith("rcm_drake"):
            for name, f in list(vars(module).items()):
                if name in names and callable(f):
                    monkeypatch.setattr(module, name, wrap(name, f))
    build_closed_loop(s)
    assert calls, "no block checked its config"
    assert ("validate_sensor_config", "rcm_drake.sensing.sensor_model",
            "rcm_drake.sensing.sensor_model") in calls
    for name, caller, owner in calls:
        assert not caller.startswith("rcm_drake.sim"), (name, caller)
        assert caller == OWN_PART.get(name, owner), (name, caller, owner)
    assert "validate_scenario" not in {name for name, _, _ in calls}
