"""The comparison's rows in worker processes are the same runs as in this process."""
import pytest

from rcm_drake.studies.compare_laws import OBSERVED, TIP_CONTACT, _run_jobs, grid_jobs, main


def test_a_row_in_a_worker_process_is_the_row_run_here():
    job = ("sine", "compare_sine", 1.0, "adaptive", None, (), True)
    (_, here, sig_here), = _run_jobs([job], 1, quick=True)
    (_, there, sig_there), = _run_jobs([job], 2, quick=True)
    assert here["duration_s"] == there["duration_s"] == 1.5
    for metric in ("rcm_error_mm", "lateral_port_force_N", "rcm_point_offset_mm"):
        assert here[metric] == there[metric], metric
    assert sig_here is not None and (sig_here["q"] == sig_there["q"]).all()


def test_observed_overrides_reach_the_observers_rows_only():
    setting = "law_settings.fallback_until_identified=true"
    jobs, plain = grid_jobs(observed_extra=[setting]), grid_jobs()
    assert len(jobs) == len(plain) == 112
    for job, row in zip(jobs, plain):
        assert job[:5] == row[:5] and job[6] == row[6]
        assert job[5] == row[5] + ((setting,) if job[3] in OBSERVED else ())
    tip = [j for j in jobs if j[0] == "tip_contact"]
    assert len(tip) == 7 and all(j[5][0] == TIP_CONTACT for j in tip)


@pytest.mark.parametrize("argv", [[], ["out", "two"], ["a", "1", "b"], ["out", "2", "--observed-set"]])
def test_bad_arguments_give_usage_and_exit_2(argv, capsys):
    assert main(argv) == 2
    assert "usage: python -m rcm_drake.studies.compare_laws OUT_DIR [WORKERS]" in capsys.readouterr().err
