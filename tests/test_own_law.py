"""A law of one's own, from a file outside the package (``controller: MODULE:FACTORY``),
with its settings from ``law_settings``: no edit to the package. The law here is the
paper's admittance with a deadband on the lateral force; with a zero deadband it must
reproduce the built-in ``adaptive`` run exactly, and the signal it exports itself is
logged and checked against the logged force it acted on."""
import textwrap

import numpy as np
import pytest

from rcm_drake.core.checks import ScenarioError
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, dump_scenario, load_scenario

LAW = textwrap.dedent('''
    """A user's law: K_adm (I - n n^T) f, zero while |(I - n n^T) f| <= deadband_N."""
    from dataclasses import dataclass

    import numpy as np
    from pydrake.systems.framework import LeafSystem

    from rcm_drake.control.laws import LAW_OUTPUT, declare_law_inputs, declare_settings, load_law_settings


    @dataclass
    class DeadbandSettings:
        K_adm: float = 0.01
        deadband_N: float = 0.0


    def check(settings, where, scenario):
        if not settings.deadband_N >= 0:
            raise ValueError(f"{where}.deadband_N must be >= 0")


    class DeadbandAdmittance(LeafSystem):
        def __init__(self, settings):
            super().__init__()
            self.settings = settings
            ports = declare_law_inputs(self)
            self.f, self.d = ports["f_rcm_hat_W"], ports["d_ins_W"]
            self.DeclareVectorOutputPort(LAW_OUTPUT, 3, self.calc_v)
            self.DeclareVectorOutputPort("f_lateral_N", 1, self.calc_f)

        def lateral(self, context):
            d = self.d.Eval(context)
            n = d / np.linalg.norm(d)
            f = self.f.Eval(context)
            return f - (f @ n) * n

        def calc_f(self, context, out):
            out.SetFromVector([np.linalg.norm(self.lateral(context))])

        def calc_v(self, context, out):
            f_lat = self.lateral(context)
            big = np.linalg.norm(f_lat) > self.settings.deadband_N
            out.SetFromVector(self.settings.K_adm * f_lat if big else np.zeros(3))


    @declare_settings(DeadbandSettings, check)
    def make_law(scenario, station):
        return DeadbandAdmittance(load_law_settings(DeadbandSettings, scenario))
''')

SHORT = ["duration_s=1.5", "output.replay=false"]


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A lab's folder: its law module and a scenario layered on the main one."""
    folder = tmp_path_factory.mktemp("lab")
    (folder / "deadband_law.py").write_text(LAW)
    K_adm = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml").gains.K_adm
    (folder / "scenario.yaml").write_text(
        f"base: {DIAGRAMS_DIR / 'breathing_iiwa.yaml'}\n"  # an absolute base
        "controller: deadband_law:make_law\n"  # a module next to the scenario file
        f"law_settings: {{K_adm: {K_adm}, deadband_N: 0.0}}\n")
    return folder


#: the tests of the two runs share one xdist worker (loadgroup): the runs happen once
SHARES_RUNS = pytest.mark.xdist_group("own_law_runs")


@pytest.fixture(scope="module")
def runs(lab):
    own = run_scenario(load_scenario(lab / "scenario.yaml", SHORT), figures=False, replay=False)
    built_in = run_scenario(load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", SHORT),
                            figures=False, replay=False)
    return own, built_in


@SHARES_RUNS
def test_own_law_with_zero_deadband_is_the_papers_law(runs):
    own, built_in = runs
    for name in ("x_rcm_W", "q", "f_port_W"):
        np.testing.assert_allclose(own.signals[name], built_in.signals[name], atol=1e-9, rtol=0)
    assert np.max(np.abs(built_in.signals["x_rcm_W"] - built_in.signals["x_rcm_W"][0])) > 1e-4


@SHARES_RUNS
def test_own_law_logs_its_own_output(runs):
    own, built_in = runs
    assert "f_lateral_N" in own.signals and "f_lateral_N" not in built_in.signals
    s = own.signals
    d = s["x_ins_W"] - s["x_ee_W"]
    n = d / np.linalg.norm(d, axis=1, keepdims=True)
    f = s["f_rcm_hat_W"]
    f_lat = np.linalg.norm(f - np.sum(f * n, axis=1, keepdims=True) * n, axis=1)
    logged = np.asarray(s["f_lateral_N"]).reshape(len(f_lat), -1)[:, 0]
    assert np.max(f_lat) > 0.05  # the breathing port pushes the shaft
    np.testing.assert_allclose(logged, f_lat, atol=1e-6)


@SHARES_RUNS
def test_deadband_leaves_more_force_on_the_port(lab, runs):
    _, built_in = runs
    s = load_scenario(lab / "scenario.yaml", SHORT + ["law_settings.deadband_N=0.3"])
    wide = run_scenario(s, figures=False, replay=False)
    assert wide.metrics["port_force_N"]["max"] > 1.5 * built_in.metrics["port_force_N"]["max"]


def test_resolve_shows_the_law_and_loads_back_equal(lab):
    s = load_scenario(lab / "scenario.yaml")
    text = dump_scenario(s)
    assert f"controller: {lab / 'deadband_law.py'}:make_law" in text
    assert "deadband_N: 0.0" in text and "law_settings:" in text
    assert load_scenario(data=text) == s


def test_a_py_path_relative_to_the_scenario(lab):
    sub = lab / "scenarios"
    sub.mkdir(exist_ok=True)
    (sub / "rel.yaml").write_text("base: ../scenario.yaml\ncontroller: ../deadband_law.py:make_law\n")
    s = load_scenario(sub / "rel.yaml")
    assert s.controller == f"{(lab / 'deadband_law.py').resolve()}:make_law"
    assert s.law_settings["deadband_N"] == 0.0  # the same law: its settings carry over


@pytest.mark.parametrize("override, field", [
    ("law_settings.deadband=0.1", "law_settings.deadband"),
    ("law_settings.deadband_N=[1]", "law_settings.deadband_N"),
    ("controller=deadband_law:nope", "controller"),
    ("controller=no_such_module:make_law", "controller"),
    ("controller=missing.py:make_law", "controller"),
])
def test_bad_law_input_names_the_field(lab, override, field):
    with pytest.raises(ScenarioError) as e:
        load_scenario(lab / "scenario.yaml", [override])
    assert str(e.value).startswith(field) and "\n" not in str(e.value)


def test_another_controller_drops_the_laws_settings(lab):
    s = load_scenario(lab / "scenario.yaml", ["controller=adaptive"])
    assert s.law_settings == {}
    with pytest.raises(ScenarioError, match=r"^law_settings.deadband_N: unknown key; allowed keys here: none"):
        load_scenario(lab / "scenario.yaml", ["controller=adaptive", "law_settings.deadband_N=1"])
