"""The notebooks run top to bottom (short durations) and produce what they
show."""
import shutil
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path, monkeypatch):
    monkeypatch.setenv("RCM_DRAKE_QUICK", "1")
    monkeypatch.setenv("RCM_DRAKE_OUT", str(tmp_path))
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                   for o in c.get("outputs", []))
    if "adaptive_vs_fixed" in path.stem:
        assert (tmp_path / "compare_rcm_error.png").stat().st_size > 10_000
        assert "adaptive" in text and "fixed_rcm" in text
    if "tip_contact" in path.stem:
        assert "case 2" in text or "case 2.0" in text
    if "inspect" in path.stem:
        assert "estimator" in text and "ft_wrench_S" in text
        svgs = [o["data"]["image/svg+xml"] for c in nb.cells if c.cell_type == "code"
                for o in c.get("outputs", []) if "image/svg+xml" in o.get("data", {})]
        if shutil.which("dot"):  # the diagram is shown as a picture, not as text
            assert len(svgs) == 1 and "<svg" in svgs[0] and "station" in svgs[0]
            assert "digraph" not in text
    if "side_by_side" in path.stem:
        for name in ("compare_rcm_error.png", "compare_rcm_point_offset.png"):
            assert (tmp_path / name).stat().st_size > 10_000
        assert "hybrid+tracker" in text and "no estimator knows the axial position" in text
    if "by_hand" in path.stem:  # the notebook asserts the equality itself; it printed it
        assert "largest difference from the hand-built loop" in text


def test_there_are_five_notebooks():
    assert len(NOTEBOOKS) == 5
