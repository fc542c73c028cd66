"""The research notebook (experiments/tour.py, Jupytext percent format) runs top to bottom."""

import runpy
from pathlib import Path

TOUR = Path(__file__).resolve().parents[1] / "experiments" / "tour.py"


def test_tour_runs_and_its_checks_hold(tmp_path, monkeypatch):
    monkeypatch.setenv("TOUR_OUT", str(tmp_path))
    monkeypatch.setenv("TOUR_CM_POINTS", "5")
    names = runpy.run_path(str(TOUR), run_name="__main__")
    assert names["gradient_error"] < 1e-5  # envelope gradient vs central differences, off the kink
    assert all(claim["holds"] for claim in names["found"])
    assert abs(float(names["results"]["(29) with uncertainty"].rho) - 0.6041) < 1e-3
    assert (tmp_path / "tour_fig6.png").read_bytes()[:4] == b"\x89PNG"
