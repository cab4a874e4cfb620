"""`rcm-drake bench --quick` runs and writes valid JSON (a smoke test: no
timing is asserted; speed is reported by the benchmark, not tested)."""
import json

from rcm_drake.cli import main
from rcm_drake.studies.bench import TICK_LAWS


def test_bench_quick_writes_json_and_markdown(tmp_path):
    assert main(["bench", "--quick", "--out", str(tmp_path)]) == 0
    r = json.loads((tmp_path / "bench.json").read_text())
    c = r["closed_loop_vs_plant"]
    assert c["closed_loop_rtf_median"] > 0 and c["plant_only_rtf_median"] > 0
    assert abs(c["ratio_closed_to_plant"]
               - c["closed_loop_rtf_median"] / c["plant_only_rtf_median"]) < 1e-12
    k = r["control_chain_vs_diff_ik"]
    assert k["samples"] > 0 and k["chain_us_median"] > 0 and k["diff_ik_us_median"] > 0
    assert k["diff_ik_failures"] == 0
    t = r["control_tick"]  # the controller's cost per tick, by law (issue 19)
    assert [row["law"] for row in t["rows"]] == list(TICK_LAWS)
    assert {"adaptive (blocks)", "hybrid (blocks)"} <= set(TICK_LAWS)  # the assembly fusing replaces
    for row in t["rows"]:
        k = row["control_tick_us"]
        assert k["count"] == round(t["duration_s"] / 1e-3)  # compare_sine: 1 ms control
        assert 0 < k["p50"] <= k["p99"] <= k["max"] and 0.0 <= k["over_budget"] <= 1.0
        assert abs(row["p99_over_diff_ik"] - k["p99"] / t["diff_ik_us_median"]) < 1e-9
    assert t["diff_ik_failures"] == 0 and t["clock"]["ratio_timed_to_untimed"] > 0
    rows = r["accuracy"]["rows"]
    assert len(rows) == 2  # quick: 0.25 Hz at two wall stiffnesses
    for row in rows:
        # Even in the short run the baseline drags the port much harder.
        assert row["fixed_rcm"]["port_force_N_steady_max"] > 5 * row["adaptive"]["port_force_N_steady_max"]
    noise = r["noise"]["rows"]
    assert [row["noise_scale"] for row in noise] == [0.0, 3.0]  # quick: two of the four levels
    assert all(0.0 <= row["wrong_case_fraction"] <= 1.0 for row in noise)
    assert len(r["cost_growth"]["rows"]) == 2
    assert r["profile"]["rows"]
    sw = r["sweep"]
    assert sw["runs"] == 4 and sw["serial_s"] > 0
    assert abs(sw["speedup_2_over_1"] - sw["workers1_s"] / sw["workers2_s"]) < 1e-12
    md = (tmp_path / "bench.md").read_text()
    assert "closed loop / plant alone" in md and "Cost growth" in md
    assert "cost per control tick" in md and "p99 / diff-IK" in md
    assert "speed-up 2 workers / 1" in md
