"""The comparison's rows in worker processes are the same runs as in this process."""
import pytest

from rcm_drake.studies.compare_laws import _run_jobs, main


def test_a_row_in_a_worker_process_is_the_row_run_here():
    job = ("sine", "compare_sine", 1.0, "adaptive", None, (), True)
    (_, here, sig_here), = _run_jobs([job], 1, quick=True)
    (_, there, sig_there), = _run_jobs([job], 2, quick=True)
    assert here["duration_s"] == there["duration_s"] == 1.5
    for metric in ("rcm_error_mm", "lateral_port_force_N", "rcm_point_offset_mm"):
        assert here[metric] == there[metric], metric
    assert sig_here is not None and (sig_here["q"] == sig_there["q"]).all()


@pytest.mark.parametrize("argv", [[], ["out", "two"], ["a", "1", "b"]])
def test_bad_arguments_give_usage_and_exit_2(argv, capsys):
    assert main(argv) == 2
    assert "usage: python -m rcm_drake.studies.compare_laws OUT_DIR [WORKERS]" in capsys.readouterr().err
