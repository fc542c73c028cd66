"""Fig. 6: each point is 1 / rho*(1 N) (checked by re-solving at that load), the REWS of
Sec. V-A against the r x f construction, the claims, the files and the command."""

import csv
import json

import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.core.types import Status
from jaxgrasp.paper import fig6, table2
from jaxgrasp.robot import contacts as contacts_lib
from jaxgrasp.solve import solve


@pytest.fixture(scope="module")
def small():
    return fig6.sweep(p_max_mm=(0.0, 3.0), cm_max_mm=10.0, cm_points=3)


def test_points_are_the_largest_load_by_homogeneity(small):
    hand = table2.standin_hand()
    q = hand.mj.key("table2").qpos
    for m, model in enumerate(small.models):
        touch = contacts_lib.posture_contacts(hand, jnp.asarray(q), table2.cylinder(), (0, 1, 2), model)
        for p, d in [(1, 2), (0, 1)]:
            load = float(small.load[m, p, d])
            p_max, cm = small.p_max_mm[p] * 1e-3, small.cm_mm[d] * 1e-3
            # The REWS from the load and a CM box (r x f), at the largest load found:
            problem = contacts_lib.grasp_problem(touch.contacts, hand, model=model, load=load,
                                                 cm_deviation=(cm, 0.0, cm), p_max_object=p_max,
                                                 p_max_finger=p_max)
            at_limit = solve(problem)
            assert float(at_limit.rho) == pytest.approx(1.0, rel=1e-7)
            heavier = solve(problem.replace(rews=problem.rews * 1.01))
            assert Status(int(heavier.status)) is Status.CANNOT_GRASP


def test_rews_vertices_are_the_cm_box_moments():
    from jaxgrasp.core.rews import load_vertices, unique_vertices

    ours = fig6.rews_vertices(2.0, 0.004)
    expected = unique_vertices(load_vertices(2.0, (0.0, -1.0, 0.0), (0.004, 0.0, 0.004)))
    key = lambda v: sorted(map(tuple, np.round(np.asarray(v), 12)))  # noqa: E731
    assert key(ours) == key(expected)


def test_claims_follow_the_numbers(small):
    found = fig6.claims(small)
    assert [c["holds"] for c in found] == [True, True, True]
    broken = fig6.Fig6(models=small.models, p_max_mm=small.p_max_mm, cm_mm=small.cm_mm,
                       rho=small.rho, load=small.load[:, ::-1, ::-1].copy(), status=small.status,
                       seconds={})
    assert [c["holds"] for c in fig6.claims(broken)][:2] == [False, False]


def test_tolerated_p_max_interpolates_the_crossing():
    found = fig6.tolerated_p_max(2.0, "fpc", p_max_mm_max=3.0, step_mm=0.5)
    hand = table2.standin_hand()
    p = found["p_max_mm"] * 1e-3
    problem = fig6.problems("fpc", np.array([p]), np.array([0.0]), hand)
    load = 1.0 / float(solve(problem).rho[0])
    assert 0.0 < found["p_max_mm"] < 3.0
    assert load == pytest.approx(2.0, rel=0.02)  # linear interpolation on a 0.5 mm grid


def test_command_writes_csv_json_png(tmp_path, capsys):
    from jaxgrasp.cli import main

    assert main(["fig6", "--out", str(tmp_path), "--p-max", "0,3", "--cm-max", "10",
                 "--cm-points", "3"]) == 0
    out = capsys.readouterr().out
    assert "STAND-IN" in out and "[holds]" in out
    rows = list(csv.DictReader(open(tmp_path / "fig6.csv")))
    assert len(rows) == 2 * 2 * 3 and {r["model"] for r in rows} == {"fpc", "soft"}
    record = json.loads((tmp_path / "fig6.json").read_text())
    assert len(record["points"]) == 12 and len(record["claims"]) == 4
    assert (tmp_path / "fig6.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["fig6", "--p-max", "-1", "--out", str(tmp_path)]) == 2
    assert "--p-max" in capsys.readouterr().err
