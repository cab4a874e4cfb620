"""Figures: the PNGs are written, and what they plot is the input data."""

import math

import matplotlib.image as mpimg
import numpy as np
import pytest

from rcm_drake.outputs import figures as P

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
N_AX = np.array([0.0, 0.6, -0.8])  # shaft axis
U = np.array([1.0, 0.0, 0.0])  # lateral
V = np.cross(N_AX, U)  # lateral
L = 0.3
A = 0.004  # m, lateral trocar amplitude


def col(a):
    return np.asarray(a, dtype=float).reshape(-1, 1)


def make_run(n=2000, dt=0.005, amp=A):
    t = np.arange(n) * dt
    x_ee = np.column_stack([0.4 + 0.02 * np.sin(t), np.full(n, 0.1), np.full(n, 0.6)])
    x_ins = x_ee + L * N_AX
    eta = 0.25 + 0.02 * np.tanh(t)
    lat = amp * np.sin(2 * np.pi * 0.5 * t)
    x_trocar = x_ee + L * 0.3 * N_AX + col(lat) * U
    f_port = col(-500 * lat) * U + col(0.3 * np.cos(t)) * V
    f_hat = f_port + col(0.1 * np.sin(3 * t)) * V
    case = np.ones(n, dtype=int)
    case[200:400] = 2
    case[1500:] = 2
    contact = (t >= 4.0) & (t < 6.0)
    f_tip = col(contact) * (1.5 * V)
    gamma = 0.25 + 0.5 * (case == 2)
    gamma[700] = 1e6  # a spike (near-zero lateral force) must not flatten the plot
    return {
        "t": t,
        "x_trocar_W": x_trocar,
        "x_ee_W": x_ee,
        "x_ins_W": x_ins,
        "x_ins_desired_W": x_ins + col(1e-3 * np.exp(-t)) * U,
        "v_ins_W": np.zeros((n, 3)),
        "v_ins_desired_W": col(2e-3 * np.exp(-t)) * V,
        "f_port_W": f_port,
        "f_tip_W": f_tip,
        "f_rcm_hat_W": f_hat,
        "f_ins_hat_W": 0.9 * f_tip,
        "gamma_hat": gamma,
        "eta": eta,
        "case": case,
        "q": np.zeros((n, 7)),
        "q_cmd": np.zeros((n, 7)),
    }


def line(ax, label):
    (ln,) = [ln for ln in ax.get_lines() if ln.get_label() == label]
    return ln


def png_size(path):
    b = path.read_bytes()
    assert b[:8] == PNG_SIGNATURE
    return int.from_bytes(b[16:20], "big"), int.from_bytes(b[20:24], "big")


def test_write_figures_files(tmp_path):
    run = make_run()
    npz = tmp_path / "signals.npz"
    np.savez(npz, **run)
    with np.load(npz) as loaded:
        paths = P.write_figures(loaded, tmp_path / "figs", title="breathing")
    names = sorted(p.name for p in paths)
    assert names == sorted(["port_force.png", "gamma_eta.png", "tip_errors.png",
                            "rcm_error.png", "paths_3d.png"])
    for p in paths:
        assert p.exists() and p.stat().st_size > 20_000
        img = mpimg.imread(p)
        assert img[..., :3].std() > 0.05  # not a blank canvas
    # Pixel size = figure size x dpi (no tight bbox cropping).
    assert png_size(tmp_path / "figs" / "rcm_error.png") == (960, 540)
    assert png_size(tmp_path / "figs" / "port_force.png") == (960, 720)


def test_rcm_error_figure_plots_the_input():
    run = make_run()
    (ax,) = P.figure_rcm_error(run).axes
    ln = line(ax, "trocar to shaft axis")
    np.testing.assert_array_equal(ln.get_xdata(), run["t"])
    expected_mm = 1e3 * A * np.abs(np.sin(2 * np.pi * 0.5 * run["t"]))
    np.testing.assert_allclose(ln.get_ydata(), expected_mm, atol=1e-9)
    # Dashed: to x_rcm, which also includes the slip 0.3 - eta along the shaft.
    off = line(ax, "trocar to x_rcm").get_ydata()
    np.testing.assert_allclose(off, np.hypot(1e3 * L * (0.3 - run["eta"]), expected_mm), atol=1e-9)


def test_port_force_figure_overlays_estimate():
    run = make_run()
    ax_mag, ax_xyz = P.figure_port_force(run).axes
    np.testing.assert_allclose(line(ax_mag, "|f_port| (true)").get_ydata(),
                               np.linalg.norm(run["f_port_W"], axis=1))
    for i, c in enumerate("xyz"):
        est = line(ax_xyz, f"f_rcm_hat {c}")
        assert est.get_linestyle() == "--"
        np.testing.assert_array_equal(est.get_ydata(), run["f_rcm_hat_W"][:, i])
        np.testing.assert_array_equal(line(ax_xyz, f"f_port {c}").get_ydata(), run["f_port_W"][:, i])
    # One contact interval shaded, t in [4, 6).
    spans = [p for p in ax_mag.patches if p.get_gid() == "contact"]
    assert len(spans) == 1
    assert spans[0].get_x() == pytest.approx(4.0)
    assert spans[0].get_x() + spans[0].get_width() == pytest.approx(6.0)


def test_gamma_eta_case_shading_and_limits():
    run = make_run()
    t = run["t"]
    (ax,) = P.figure_gamma_eta(run).axes
    np.testing.assert_array_equal(line(ax, "gamma_hat").get_ydata(), run["gamma_hat"])
    np.testing.assert_array_equal(line(ax, "eta").get_ydata(), run["eta"])
    spans = sorted((p.get_x(), p.get_x() + p.get_width())
                   for p in ax.patches if p.get_gid() == "case2")
    np.testing.assert_allclose(spans, [(t[200], t[400]), (t[1500], t[-1])])
    lo, hi = ax.get_ylim()
    assert lo <= run["eta"].min() and hi >= run["eta"].max()
    assert hi < 10.0  # the 1e6 spike is clipped out of view


def test_paths_3d_equal_aspect_and_rcm_path():
    run = make_run()
    (ax,) = P.figure_paths_3d(run).axes
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    x, y, z = lines["RCM (x_rcm)"].get_data_3d()
    expected = 1e3 * (run["x_ee_W"] + run["eta"][:, None] * (run["x_ins_W"] - run["x_ee_W"]))
    np.testing.assert_allclose(np.column_stack([x, y, z]), expected)
    widths = [np.diff(lim)[0] for lim in (ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d())]
    assert widths == pytest.approx([widths[0]] * 3)
    # The shaft spans 0.8 * 300 mm in z: the cube holds it.
    assert widths[0] >= 0.8 * 1e3 * L


def test_comparison(tmp_path):
    runs = {"adaptive": make_run(amp=0.001), "fixed_rcm": make_run(amp=0.006)}
    fig = P.figure_comparison(runs)
    top, bottom = fig.axes
    assert [ln.get_label() for ln in top.get_lines()] == ["adaptive", "fixed_rcm"]
    for ln, amp in zip(top.get_lines(), (0.001, 0.006)):
        expected = 1e3 * amp * np.abs(np.sin(np.pi * runs["adaptive"]["t"]))
        np.testing.assert_allclose(ln.get_ydata(), expected, atol=1e-9)
    np.testing.assert_allclose(bottom.get_lines()[1].get_ydata(),
                               np.linalg.norm(runs["fixed_rcm"]["f_port_W"], axis=1))
    # Port force on top -> RCM error below.
    top2, bottom2 = P.figure_comparison(runs, quantity="port_force_N").axes
    assert math.isclose(bottom2.get_lines()[1].get_ydata().max(), 6.0, rel_tol=1e-6)
    with pytest.raises(KeyError):
        P.figure_comparison(runs, quantity="nonsense")
    out = P.write_comparison(runs, tmp_path / "cmp" / "compare_rcm_error.png")
    assert out.exists() and out.stat().st_size > 20_000
    assert png_size(out) == (960, 720)
