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
                 "--metrics", "min_singular_value", "--out", str(tmp_path)]) == 0
    records = [json.loads(line) for line in (tmp_path / "rank.jsonl").read_text().splitlines()]
    assert len(records) == 256
    # --metrics: every reachable record carries the metric, the summary its correlation.
    assert all((r["min_singular_value"] is None) == (r["status"] == "unreachable")
               and (r["min_singular_value"] is None or r["min_singular_value"] > 0)
               for r in records)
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
    assert -1 <= summary["metrics_spearman_with_rho"]["min_singular_value"] <= 1
    # Changing only the simulation options and the display-only --top re-renders the
    # finished sweep: nothing is computed again, no --restart needed.
    capsys.readouterr()
    assert main(["rank", "--n", "256", "--seed", "0", "--top", "5", "--chunk-size", "128",
                 "--metrics", "min_singular_value", "--out", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert "2 of 2 chunks were already done" in captured.err
    assert "top 5 by rho*" in captured.out
    again = [json.loads(line) for line in (tmp_path / "rank.jsonl").read_text().splitlines()]
    assert all(r.get("simulation") is None for r in again)
    assert [r["index"] for r in again] == [r["index"] for r in records]


def test_classical_metrics_of_candidates_are_qhulls_and_numpys(setup):
    """`rank --metrics`: each candidate's epsilon from its own contacts, in the
    object frame, equals Qhull's; its smallest singular value numpy's (torque rows / L); an
    unreachable candidate gets NaN (None in its record)."""
    from jaxgrasp.core import grasp
    from jaxgrasp.planning import quality

    _, _, ranking = setup
    result = ranking.result
    picked = np.concatenate([ranking.order[:5], np.flatnonzero(~np.asarray(result.reachable))[:1]])
    problem = jax.tree_util.tree_map(lambda a: a[picked], result.problem)
    reachable = np.asarray(result.reachable)[picked]
    assert reachable[:5].all() and not reachable[5]
    values = rank.classical_metrics(problem, reachable, ("epsilon_l1", "min_singular_value"))
    c = problem.contacts
    for k in range(5):
        W = quality.contact_wrenches(c.position[k], c.normal[k], float(problem.mu_s[k]),
                                     problem.facets, tangent=c.tangent[k])
        assert values["epsilon_l1"][k] == pytest.approx(max(quality.epsilon_hull(W), 0.0),
                                                        rel=1e-7, abs=1e-9)
        G = grasp.grasp_matrix_numpy(np.asarray(c.position[k]), np.asarray(c.normal[k]),
                                     problem.model)
        G[3:] /= np.max(np.linalg.norm(np.asarray(c.position[k]), axis=1))  # torques / L
        assert values["min_singular_value"][k] == pytest.approx(
            np.linalg.svd(G, compute_uv=False)[-1], rel=1e-10)
    assert np.isnan(values["epsilon_l1"][5]) and np.isnan(values["min_singular_value"][5])
    assert (values["epsilon_l1"][:5] > 0).any()
