"""What the payload's rotational inertia does to the RCM force estimate
(rcm_drake.studies.payload_inertia; docs/hybrid.md, "The payload's rotational inertia"):
the identified payload keeps the model's inertia, so its effect is bounded by running
the estimator again on a logged run with the inertia off by 50 %. Case 1 (the force at
the RCM, what the laws act on without a tip contact) does not depend on it at all; case
2 and gamma_hat do (through the moment), linearly."""
import numpy as np
import pytest

from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario
from rcm_drake.studies.payload_inertia import inertia_effect


@pytest.fixture(scope="module")
def effect():
    s = load_scenario(DIAGRAMS_DIR / "compare_sine.yaml", ["duration_s=1.0"])
    assert s.payload.source == "identified" and s.controller_inputs.mode == "measured"
    return inertia_effect(s, stride=2)


def test_case_1_does_not_depend_on_the_rotational_inertia(effect):
    for accelerations in ("used", "true"):
        for factor in ("0.5", "1.5"):
            assert effect["accelerations"][accelerations][factor]["f_rcm_case1_W"]["max_N"] == 0.0


def test_case_2_does_linearly(effect):
    inertia = np.array(effect["inertia_cm_S"])
    assert np.all(np.linalg.eigvalsh(inertia) > 0)  # the model's, about the centre of mass
    for accelerations in ("used", "true"):
        low, high = (effect["accelerations"][accelerations][f]["f_rcm_case2_W"] for f in ("0.5", "1.5"))
        assert low["rms_N"] > 1e-4  # the moment sees the shaft's angular acceleration
        # linear in the inertia: -50 % and +50 % change the estimate by the same amount
        assert high["rms_N"] == pytest.approx(low["rms_N"], rel=1e-6)
