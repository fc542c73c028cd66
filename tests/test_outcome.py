"""The score-against-outcome study (jaxgrasp/sim/outcome.py, experiments/score_vs_outcome.py):
strata, input policies, the analysis on synthetic data with known answers, the
failing moment, the C replay, and the study end to end at its tiny size."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from jaxgrasp.core.types import Status
from jaxgrasp.paper import table2
from jaxgrasp.robot import hand as hand_lib
from jaxgrasp.sim import outcome, simulate
from jaxgrasp.sim import plans as plans_lib

ROOT = Path(__file__).resolve().parents[1]
G, O, F, U = (int(s) for s in (Status.GRASPABLE, Status.CANNOT_GRASP, Status.FRICTION_INFEASIBLE,
                               Status.UNREACHABLE))


def _study():
    spec = importlib.util.spec_from_file_location("score_vs_outcome",
                                                  ROOT / "experiments" / "score_vs_outcome.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_strata_and_selection():
    status_29 = np.array([G, O, F, F, U, G, O, F])
    status_6 = np.array([G, G, G, F, U, O, F, O])
    strata = outcome.stratum_of(status_29, status_6)
    # (6) must have a solution in every stratum (index 6: over the limits by (29), none by (6)).
    assert strata.tolist() == ["graspable", "over_torque", "friction_29_only", "", "",
                               "graspable", "", "friction_29_only"]
    chosen = outcome.select(strata, 1, seed=3)
    assert sorted(strata[chosen].tolist()) == sorted(outcome.STRATA)
    assert np.all(np.diff(chosen) > 0)
    assert outcome.select(strata, 5, seed=0).tolist() == [0, 1, 2, 5, 7]


def _row(offset_29=None):
    return {"object": "o", "candidate": 0, "q": [0.1, 0.2], "offset_29": offset_29,
            "normal_29_N": None if offset_29 is None else [1.0, 2.0],
            "offset_6": [0.01, -0.02], "normal_6_N": [0.5, 1.5], "stratum": "graspable"}


def test_policies_plan_and_generic_squeeze():
    q = np.array([0.1, 0.2])
    planned, source = outcome.policy_inputs(_row([0.03, 0.04]), "planned", 0.0)
    assert source == "(29)" and planned == pytest.approx(q + [0.03, 0.04])
    fallback, source = outcome.policy_inputs(_row(), "planned", 0.0)
    assert source == "(6)" and fallback == pytest.approx(q + [0.01, -0.02])
    # The offset of (30) is linear in gamma: scaling (6)'s by 6 / 2 gives 6 N in total.
    generic, _ = outcome.policy_inputs(_row([0.03, 0.04]), "generic", 6.0)
    assert generic - q == pytest.approx(3.0 * np.array([0.01, -0.02]))
    assert outcome.generic_normal([_row([0.0, 0.0]), _row()], "median") == pytest.approx(2.5)
    with pytest.raises(ValueError, match="generic_normal_N"):
        outcome.generic_normal([_row()], -1.0)
    with pytest.raises(ValueError, match="policy"):
        outcome.policy_inputs(_row(), "squeeze", 1.0)


def test_score_columns_judge_unsolved_candidates_worst():
    rows = [{"rho_29": 0.5, "epsilon_l1": 0.2}, {"rho_29": None, "epsilon_l1": None},
            {"rho_29": 2.0, "epsilon_l1": 0.1}]
    scores = outcome.score_columns(rows, ("rho_29", "epsilon_l1"))
    assert scores["rho_29"].tolist() == [-0.5, -np.inf, -2.0]
    assert scores["epsilon_l1"].tolist() == [0.2, -np.inf, 0.1]


def _synthetic(n=400, trials=20, seed=0):
    """Candidates whose success probability rises with a latent quality: the
    score "good" is the quality, "noise" independent of it, "bad" its negative."""
    rng = np.random.default_rng(seed)
    quality = rng.normal(size=n)
    p = scipy.stats.norm.cdf(2.0 * quality)
    success = rng.random((n, trials)) < p[:, None]
    rows, trial_rows = [], []
    for i in range(n):
        rows.append({"object": "ab"[i % 2], "candidate": i, "stratum": outcome.STRATA[i % 3],
                     "good": quality[i], "noise": rng.normal(), "bad": -quality[i]})
        for policy in outcome.POLICIES:
            groups = ["A" if s else "D" for s in success[i]]
            trial_rows.append({"object": "ab"[i % 2], "candidate": i, "policy": policy,
                               "groups": groups})
    return rows, trial_rows, success


def test_analysis_on_synthetic_outcomes_has_the_known_answers():
    rows, trial_rows, success = _synthetic()
    result = outcome.analyse(rows, trial_rows, ("good", "noise", "bad"), resamples=200)
    for policy in outcome.POLICIES:
        scores = result[policy]["scores"]
        # Per-trial AUROC by direct pair counting (independent of the rank formula).
        flat = np.repeat([r["good"] for r in rows], success.shape[1])
        ok = success.reshape(-1)
        pos, neg = flat[ok], flat[~ok]
        pairs = (pos[:, None] > neg[None, :]).mean() + 0.5 * (pos[:, None] == neg[None, :]).mean()
        assert scores["good"]["auroc"] == pytest.approx(pairs, abs=1e-12)
        assert scores["bad"]["auroc"] == pytest.approx(1 - pairs, abs=1e-12)
        assert abs(scores["noise"]["auroc"] - 0.5) < 0.05
        low, high = scores["noise"]["auroc_interval"]
        assert low < 0.5 < high
        assert scores["good"]["auroc_interval"][0] > 0.75
        assert scores["good"]["spearman"] > 0.8 > 0.0 > -0.8 > scores["bad"]["spearman"]
        deciles = [b["success_rate"] for b in scores["good"]["calibration"]]
        assert len(deciles) == 10 and deciles[0] < 0.1 and deciles[-1] > 0.9
        assert set(scores["good"]["auroc_by_object"]) == {"a", "b"}
        assert result[policy]["success_rate"] == pytest.approx(success.mean())


def test_pool_weights_undo_the_strata_shares():
    """Weighting each candidate by its stratum's pool count over its sampled
    count gives the AUROC of the pool: here equal to the AUROC of the pool's
    candidates repeated by those counts."""
    rows, trial_rows, success = _synthetic(n=60, trials=4, seed=3)
    pool = {"a": {"strata": {"graspable": 40, "over_torque": 10, "friction_29_only": 200}},
            "b": {"strata": {"graspable": 5, "over_torque": 50, "friction_29_only": 100}}}
    weights = outcome.pool_weights(rows, pool)
    for obj in "ab":
        for stratum, count in pool[obj]["strata"].items():
            mine = [k for k, r in enumerate(rows) if (r["object"], r["stratum"]) == (obj, stratum)]
            assert weights[mine].sum() == pytest.approx(count)
    result = outcome.analyse(rows, trial_rows, ("good",), resamples=20, pool=pool)
    got = result["planned"]["scores"]["good"]["auroc_pool_weighted"]
    # The same by repetition: integer weights x 10 (10 / 10 per stratum share).
    copies = np.rint(weights * 10).astype(int)
    assert np.allclose(copies, weights * 10)
    score = np.repeat([r["good"] for r in rows], copies)
    trials = np.repeat(success, copies, axis=0)
    assert got == pytest.approx(outcome.trial_auroc(score, trials), abs=1e-12)
    by_stratum = result["planned"]["scores"]["good"]["auroc_by_stratum"]
    mask = np.array([r["stratum"] == "graspable" for r in rows])
    assert by_stratum["graspable"] == pytest.approx(
        outcome.trial_auroc(np.array([r["good"] for r in rows])[mask], success[mask]))


def test_disagreements_are_the_largest_rank_gaps():
    rows = [{"object": "a", "candidate": i, "stratum": "graspable", "x": float(i),
             "y": float(i if i != 0 else 9)} for i in range(10)]
    trial_rows = [{"object": "a", "candidate": i, "policy": "planned", "groups": ["A", "D"]}
                  for i in range(10)]
    cases = outcome.disagreements(rows, trial_rows, "x", "y", "planned", top=1)
    assert cases[0]["candidate"] == 0 and cases[0]["success_rate"] == 0.5


def test_first_failure_finds_the_slip():
    schedule = simulate.Schedule()
    n, n_lift = simulate.trial_steps(schedule)
    _, lift = simulate.set_points(schedule, schedule.timestep * np.arange(n), 0.0, 0.0)
    assert simulate.first_failure(lift, schedule) is None  # follows the lift
    # Never lifted: fails once the set point is a quarter of the lift above it.
    stays = simulate.first_failure(np.zeros(n), schedule)
    want = n_lift + int(np.floor(0.25 * schedule.lift_s / schedule.timestep)) + 1
    assert abs(stays - want) <= 1 and lift[stays] > 0.25 * schedule.lift_m >= lift[stays - 1]


@pytest.fixture(scope="module")
def table2_trial():
    hand = table2.standin_hand()
    obj = table2.cylinder()
    fingers = tuple(hand.finger_index(f) for f in table2.STANDIN_FINGERS)
    q = hand.mj.key("table2").qpos
    settings = {"model": "fpc", "load": 1.0}
    p = plans_lib.plan(hand, obj, q, fingers, settings, "uncertain")
    schedule = simulate.Schedule(close_s=0.1, settle_s=0.05, lift_s=0.1, hold_s=0.05)
    scene = plans_lib.scene_for(hand, hand_lib.mjcf_text("kanazawa_standin"), obj, fingers,
                                settings, "fpc", schedule, "fingertips")
    inputs = simulate.draw_trials(q, q + p.offset, 2, 0, 1.0, plans_lib.perturbation_of(settings))
    return scene, inputs, schedule


def test_replay_is_the_simulated_trial(table2_trial):
    scene, inputs, schedule = table2_trial
    outcomes = simulate.simulate(scene, inputs, schedule, engine="c")
    n, n_lift = simulate.trial_steps(schedule)
    for i in range(len(inputs)):
        moments = (0, n_lift, n)
        replay = simulate.replay_c(scene, inputs, i, schedule, moments)
        _, data = next(replay)
        y0 = data.xpos[scene.object_body][1]  # before any step: the trial's start height
        for steps, (m, data) in zip(moments[1:], replay):
            y = data.xpos[scene.object_body][1]
            assert y - y0 == pytest.approx(outcomes.height[i, steps - 1], abs=1e-12)
            assert data.time == pytest.approx(steps * schedule.timestep)


def test_study_end_to_end_at_the_tiny_size(tmp_path, capsys):
    study = _study()
    out = tmp_path / "study"
    assert study.main(["--size", "tiny", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    config = study.read_config(ROOT / "configs" / "score_vs_outcome.toml", "tiny")
    per_stratum = config["study"]["per_stratum"]
    want = sum(min(per_stratum, count) for pool in summary["pool"].values()
               for count in pool["strata"].values())
    rows = [r for line in (out / "candidates" / "results.jsonl").read_text().splitlines()
            for r in json.loads(line)["rows"]]
    trial_rows = [json.loads(line) for line in
                  (out / "trials" / "results.jsonl").read_text().splitlines()]
    assert summary["candidates"] == len(rows) == want > 0
    assert len(trial_rows) == 2 * len(rows)
    assert {r["policy"] for r in trial_rows} == set(outcome.POLICIES)
    for r in trial_rows:
        assert len(r["groups"]) == config["study"]["trials"]
        assert r["successes"] == sum(g == "A" for g in r["groups"])
    # The generic policy's set points squeeze every grasp with the same total normal force.
    items = outcome.trial_items(rows, ("generic",), summary["generic_normal_N"])
    for row, item in zip(rows, items):
        scale = summary["generic_normal_N"] / np.sum(row["normal_6_N"])
        assert np.asarray(item["q_desired"]) - row["q"] == pytest.approx(
            scale * np.asarray(row["offset_6"]), abs=1e-12)
    # AUROC of feasibility of (29) recomputed from the records by pair counting.
    planned = {(t["object"], t["candidate"]): t for t in trial_rows if t["policy"] == "planned"}
    flat = np.array([r["feasible_29"] for r in rows for _ in range(config["study"]["trials"])])
    ok = np.array([g == "A" for r in rows for g in planned[(r["object"], r["candidate"])]["groups"]])
    if ok.any() and not ok.all():
        pos, neg = flat[ok], flat[~ok]
        want_auroc = ((pos[:, None] > neg[None, :]).mean()
                      + 0.5 * (pos[:, None] == neg[None, :]).mean())
        got = summary["analysis"]["planned"]["scores"]["feasible_29"]["auroc"]
        assert got == pytest.approx(want_auroc, abs=1e-12)
    assert (out / "calibration.png").stat().st_size > 0
    assert all((out / name).stat().st_size > 0 for name in summary["pictures"])
    assert "AUROC" in capsys.readouterr().out
    # A rerun resumes: nothing is simulated again and the answer is the same.
    before = (out / "trials" / "results.jsonl").read_text()
    assert study.main(["--size", "tiny", "--out", str(out), "--quiet"]) == 0
    assert (out / "trials" / "results.jsonl").read_text() == before
    again = json.loads((out / "summary.json").read_text())
    assert again["analysis"] == summary["analysis"]


def test_study_config_errors_name_the_field(tmp_path, capsys):
    study = _study()
    text = (ROOT / "configs" / "score_vs_outcome.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('engine = "c"', 'engine = "bullet"'))
    assert study.main(["--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "study.engine" in capsys.readouterr().err
    assert study.main(["--size", "huge", "--out", str(tmp_path / "o")]) == 2
    assert "--size 'huge'" in capsys.readouterr().err
    bad.write_text(text.replace("per_stratum = 50 ", "per_stratum = 0 ", 1))
    assert study.main(["--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "study.per_stratum" in capsys.readouterr().err
    for edit, field in ((("load = 1.0 ", "# "), "grasp.load"), (('model = "fpc"', 'model = "x"'), "model"),
                        (("bootstrap = 1000", "bootstrap = 1000\nbootstraps = 5"), "study.bootstraps"),
                        (('generic_normal_N = "median"', "generic_normal_N = inf"),
                         "study.generic_normal_N"),
                        (("cm_deviation = [0.001, 0.0, 0.001]", "cm_deviation = 0.001"),
                         "grasp.cm_deviation")):
        bad.write_text(text.replace(*edit, 1))
        assert study.main(["--config", str(bad), "--out", str(tmp_path / "o")]) == 2
        assert field in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_paired_auroc_difference_covers_the_known_gap():
    """Two scores of one latent quality, one with added noise: the paired
    difference is positive, its interval excludes 0 and is narrower than the
    unpaired intervals' overlap would suggest; a score against itself is 0."""
    rows, trial_rows, success = _synthetic(seed=2)
    rng = np.random.default_rng(5)
    good = np.array([r["good"] for r in rows])
    noisy = good + rng.normal(0, 1.0, good.size)
    gap = outcome.auroc_difference(good, noisy, success, resamples=200, seed=0)
    want = outcome.trial_auroc(good, success) - outcome.trial_auroc(noisy, success)
    assert gap["difference"] == pytest.approx(want, abs=1e-15) and want > 0.03
    assert 0 < gap["interval"][0] < want < gap["interval"][1]
    same = outcome.auroc_difference(good, good, success, resamples=50, seed=0)
    assert same["difference"] == 0 and same["interval"] == (0.0, 0.0)
