"""AdmittanceLaw and FixedRcmLaw: projection, magnitude, defaults, bad input."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcm_drake.control.laws.admittance import AdmittanceLaw
from rcm_drake.control.laws.fixed_rcm import FixedRcmLaw


def _perp(d, x):
    n = d / np.linalg.norm(d)
    return x - n * (n @ x)


@pytest.mark.parametrize("seed", range(10))
def test_admittance_perpendicular_and_magnitude(seed):
    rng = np.random.default_rng(seed)
    K = 0.1
    law = AdmittanceLaw(K)
    ctx = law.CreateDefaultContext()
    d, f, fd = rng.normal(size=3) * 0.3, rng.normal(size=3) * 5, rng.normal(size=3)
    law.d_ins_input.FixValue(ctx, d)
    law.f_rcm_hat_input.FixValue(ctx, f)
    # f_rcm_desired unconnected: read as zero.
    v = law.v_rcm_cmd_output.Eval(ctx)
    assert abs(v @ d) <= 1e-12 * np.linalg.norm(v) * np.linalg.norm(d) + 1e-15
    assert np.linalg.norm(v) == pytest.approx(K * np.linalg.norm(_perp(d, f)), rel=1e-12)
    # Same direction as the lateral force: the RCM yields to the body.
    np.testing.assert_allclose(v, K * _perp(d, f), atol=1e-14)
    law.f_rcm_desired_input.FixValue(ctx, fd)
    np.testing.assert_allclose(law.v_rcm_cmd_output.Eval(ctx), K * _perp(d, f - fd), atol=1e-14)


def test_admittance_axial_force_gives_no_motion():
    law = AdmittanceLaw(0.1)
    ctx = law.CreateDefaultContext()
    law.d_ins_input.FixValue(ctx, [0.0, 0.0, -0.4])
    law.f_rcm_hat_input.FixValue(ctx, [0.0, 0.0, 7.0])
    np.testing.assert_array_equal(law.v_rcm_cmd_output.Eval(ctx), 0.0)


@pytest.mark.parametrize("bad", [0.0, -0.1, float("nan"), float("inf"), "x", None])
def test_gain_validated(bad):
    with pytest.raises(ValueError, match="K_adm"):
        AdmittanceLaw(bad)
    with pytest.raises(ValueError, match="K_rcm"):
        FixedRcmLaw([0, 0, 0], bad)


def test_fixed_law_drives_rcm_to_point():
    p_fixed = np.array([0.5, 0.1, 0.3])
    law = FixedRcmLaw(p_fixed, 20.0)
    ctx = law.CreateDefaultContext()
    d = np.array([0.1, 0.0, -0.4])
    x = np.array([0.52, 0.08, 0.35])
    law.d_ins_input.FixValue(ctx, d)
    law.x_rcm_input.FixValue(ctx, x)
    v = law.v_rcm_cmd_output.Eval(ctx)
    np.testing.assert_allclose(v, 20.0 * _perp(d, p_fixed - x), atol=1e-14)
    assert abs(v @ d) < 1e-12
    assert v @ (p_fixed - x) > 0  # towards the fixed point
    with pytest.raises(ValueError, match="p_W_fixed"):
        FixedRcmLaw([0, np.nan, 0], 1.0)


vec = st.lists(
    st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.sampled_from([np.nan, np.inf, -np.inf, 1e308, 1e-308, 0.0]),
    ),
    min_size=3,
    max_size=3,
)


@settings(max_examples=80, deadline=None)
@given(f=vec, fd=vec, d=vec, x=vec, fix_desired=st.booleans())
def test_non_finite_inputs_give_finite_outputs(f, fd, d, x, fix_desired):
    law = AdmittanceLaw(0.1)
    ctx = law.CreateDefaultContext()
    law.f_rcm_hat_input.FixValue(ctx, np.array(f))
    law.d_ins_input.FixValue(ctx, np.array(d))
    if fix_desired:
        law.f_rcm_desired_input.FixValue(ctx, np.array(fd))
    v = law.v_rcm_cmd_output.Eval(ctx)
    assert np.all(np.isfinite(v))
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(d))):
        np.testing.assert_array_equal(v, 0.0)

    base = FixedRcmLaw([0.0, 0.0, 0.0], 5.0)
    bctx = base.CreateDefaultContext()
    base.x_rcm_input.FixValue(bctx, np.array(x))
    base.d_ins_input.FixValue(bctx, np.array(d))
    assert np.all(np.isfinite(base.v_rcm_cmd_output.Eval(bctx)))
