"""Candidate ranking: each score against an independent single-grasp solve."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.paper import table2
from jaxgrasp.planning import rank
from jaxgrasp.robot import contacts as contacts_lib
from jaxgrasp.robot import hand as hand_lib
from jaxgrasp.robot import objects
from jaxgrasp.solve import solve


@pytest.fixture(scope="module")
def setup():
    hand = hand_lib.load_hand("kanazawa_standin")
    obj = objects.parse_object_spec(table2.OBJECT_SPEC)
    return hand, obj, rank.rank(hand, obj, (0, 1, 2), 256, {"model": "fpc"}, seed=0)[0]


def test_scores_match_single_solves(setup):
    hand, obj, ranking = setup
    assert len(ranking.order) >= 3
    rho = ranking.rho_uncertain[ranking.order]
    assert np.all(np.diff(rho) >= 0)
    np.testing.assert_allclose(ranking.max_load[ranking.order], 1.0 / rho, rtol=1e-12)
    for i in ranking.order[:2]:
        q = jnp.asarray(ranking.result.q[i])
        touch = contacts_lib.posture_contacts(hand, q, obj, (0, 1, 2), "fpc")
        conventional = solve(contacts_lib.grasp_problem(touch.contacts, hand,
                                                        formulation="conventional"))
        assert ranking.rho_conventional[i] == pytest.approx(float(conventional.rho), rel=1e-7)
        t = ranking.max_cm_mm[i]
        at = solve(contacts_lib.grasp_problem(touch.contacts, hand,
                                              cm_deviation=(t * 1e-3, 0.0, t * 1e-3)))
        assert float(at.rho) == pytest.approx(1.0, abs=1e-7)


def test_agreement_reports_real_swaps(setup):
    _, _, ranking = setup
    found = rank.agreement(ranking, top=10)
    for i, j in found["swapped_pairs_in_top"]:
        assert ranking.rho_uncertain[i] <= ranking.rho_uncertain[j]
        assert ranking.rho_conventional[i] > ranking.rho_conventional[j]
    best = found["conventional_best"]
    assert ranking.rho_conventional[best] == np.nanmin(
        np.where(np.isfinite(ranking.rho_uncertain), ranking.rho_conventional, np.nan))


def test_rank_command_writes_best_first(tmp_path, capsys, setup):
    from jaxgrasp.cli import main

    # In chunks of 128: the same ranking as the in-memory one.
    assert main(["rank", "--n", "256", "--seed", "0", "--top", "3", "--chunk-size", "128",
                 "--simulate", "--sim-top", "2", "--sim-trials", "2", "--sim-engine", "c",
                 "--out", str(tmp_path)]) == 0
    records = [json.loads(line) for line in (tmp_path / "rank.jsonl").read_text().splitlines()]
    assert len(records) == 256
    ranked = [r for r in records if r["rank"] is not None]
    assert [r["rank"] for r in ranked] == list(range(1, len(ranked) + 1))
    assert [r["index"] for r in ranked] == [int(i) for i in setup[2].order]
    for r in ranked:
        assert r["rho_uncertain"] == pytest.approx(setup[2].rho_uncertain[r["index"]], rel=1e-9)
        expected = setup[2].max_cm_mm[r["index"]]
        assert (r["max_cm_mm"] is None) == bool(np.isnan(expected))  # e.g. rho* > 1 at 1 N
        if r["max_cm_mm"] is not None:
            assert r["max_cm_mm"] == pytest.approx(expected, rel=1e-6)
    assert (tmp_path / "rank.png").read_bytes()[:4] == b"\x89PNG"
    assert "Spearman" in capsys.readouterr().out
    # --simulate: the best two graspable survivors, planned again at their postures.
    simulated = [r for r in records if r["simulation"] is not None]
    best = [r for r in ranked if r["status"] == "graspable"][:2]
    assert [r["index"] for r in simulated] == [r["index"] for r in best]
    for r in simulated:
        sim = r["simulation"]
        assert sim["plan_rho"] == pytest.approx(r["rho_uncertain"], rel=1e-9)
        assert sum(sim["counts"][g] for g in "ABCD") + sim["counts"]["unstable"] == 2
        assert sim["group"] in "ABCD" and sim["lifted"] == (sim["counts"]["A"]
                                                            + sim["counts"]["B"]) / 2
    summary = json.loads((tmp_path / "rank_summary.json").read_text())
    assert summary["simulation"]["simulated"] == 2
    # Changing only the simulation options and the display-only --top re-renders the
    # finished sweep: nothing is computed again, no --restart needed.
    capsys.readouterr()
    assert main(["rank", "--n", "256", "--seed", "0", "--top", "5", "--chunk-size", "128",
                 "--out", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert "2 of 2 chunks were already done" in captured.err
    assert "top 5 by rho*" in captured.out
    again = [json.loads(line) for line in (tmp_path / "rank.jsonl").read_text().splitlines()]
    assert all(r.get("simulation") is None for r in again)
    assert [r["index"] for r in again] == [r["index"] for r in records]
