"""eval-sim compare: McNemar counts, paired evaluator AUROC, and the committed runs' numbers."""

from __future__ import annotations

from pathlib import Path

import pytest
from scipy.stats import binomtest

from service.cli import main
from service.errors import InvalidInput
from service.evaluation.compare import across_runs, compare, compare_markdown
from service.evaluation.report import merge, physics_differences
from service.evaluation.stats import mcnemar_exact

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "results"


@pytest.mark.parametrize(("a_only", "b_only"), [(1, 9), (20, 39), (29, 28), (0, 7), (12, 12)])
def test_mcnemar_exact_is_the_two_sided_binomial_test(a_only, b_only):
    expected = binomtest(a_only, a_only + b_only, 0.5).pvalue
    assert mcnemar_exact(a_only, b_only) == pytest.approx(expected, rel=1e-12)
    assert mcnemar_exact(b_only, a_only) == mcnemar_exact(a_only, b_only)


def test_mcnemar_exact_edges():
    assert mcnemar_exact(0, 0) == 1.0
    with pytest.raises(InvalidInput, match="a_only"):
        mcnemar_exact(-1, 2)


def _entry(lifted, probs, grasp_ll, sim, flagged=None):
    n = len(probs)
    return {
        "variants": {"default": {"success": lifted}, "evaluator": {"success": not lifted}},
        "candidates": {
            "evaluator_prob": probs,
            "in_collision": flagged or [False] * n,
            "grasp_log_likelihood": grasp_ll,
            "prior_log_likelihood": [0.0 if g is not None else None for g in grasp_ll],
        },
        "sim": {str(i): {"label": label} for i, label in sim.items()},
    }


def _record(split, trial, methods, *, set_name=None):
    return {
        "set": set_name or split,
        "split": split,
        "object": f"{split}_obj",
        "trial": trial,
        "seed": 0,
        "yaw": 0.1 * trial,
        "methods": methods,
    }


def _results(records, methods=("a", "b"), trial=None):
    return {
        "methods": {m: {} for m in methods},
        "method_order": list(methods),
        "records": records,
        "objects": [],
        "settings": {"trial": trial or {"friction": 0.8, "lift_time_s": 0.5}},
    }


def test_paired_counts_and_pooled_labels():
    # One generator, two evaluators: candidates 0..2 are the same (same log-likelihoods) in
    # different orders. a ranks the lifted one first, b last; the labels come from either run.
    lls = [-1.0, -2.0, -3.0]
    records = [
        _record(
            "similar",
            0,
            {
                "a": _entry(True, [0.9, 0.2, 0.1], lls, {0: "success"}),
                "b": _entry(False, [0.1, 0.5, 0.9], lls, {1: "failure", 2: "failure"}),
            },
        ),
        _record(
            "similar",
            1,
            {
                "a": _entry(True, [0.8, 0.3, 0.6], lls, {0: "success", 1: "collision"}),
                "b": _entry(True, [0.7, 0.2, 0.4], lls, {2: "failure"}),
            },
        ),
        _record(
            "novel",
            0,
            {
                # flagged by the pipeline's check: not executable, left out of the AUROC
                "a": _entry(
                    False, [0.9, 0.1, 0.2], lls, {0: "success", 1: "failure"}, [True, False, False]
                ),
                "b": _entry(True, [0.1, 0.9, 0.2], lls, {2: "failure"}, [True, False, False]),
            },
        ),
    ]
    # a trial without a view (the runner's record: no method entries) fails for both, as the
    # report counts it; it does not decide pairing
    no_view = {**_record("similar", 2, {}), "status": "no_view"}
    rates, quality = compare([_results([*records, no_view])], "a", "b")
    by_group = {r.group: r for r in rates}
    assert by_group["similar"].a.trials == 3
    assert (by_group["similar"].a_only, by_group["similar"].b_only) == (1, 0)
    assert (by_group["novel"].a_only, by_group["novel"].b_only) == (0, 1)
    assert by_group["all"].a.successes == 2 and by_group["all"].b.successes == 2
    assert by_group["all"].p_value == 1.0
    q = {x.group: x for x in quality}
    assert all(x.paired for x in quality)
    # similar: trial 0 labels {0: success, 1: failure, 2: failure}, trial 1 {0: success,
    # 1: collision, 2: failure}: 6 executable candidates, 2 lifted, the same for a and b.
    assert q["similar"].candidates == (6, 6) and q["similar"].lifted == (2, 2)
    assert q["similar"].auroc[0] == 1.0  # a scores both lifted ones above every other
    # b: lifted 0.1 and 0.7 against 0.5, 0.9, 0.2, 0.4: (0 + 3) / 8
    assert q["similar"].auroc[1] == pytest.approx(3 / 8)
    assert q["novel"].candidates == (2, 2) and q["novel"].lifted == (0, 0)
    variant_rates, _ = compare([_results(records)], "a", "b", ("evaluator", "default"))
    assert {r.group: r.a.successes for r in variant_rates}["similar"] == 0


def test_candidates_simulated_by_both_runs_count_their_disagreements():
    # The same three candidates; 0 simulated by both (agreeing), 1 by both (a: success,
    # b: failure), 2 by b only. a's label counts in both AUROCs; the disagreement is reported.
    lls = [-1.0, -2.0, -3.0]
    record = _record(
        "similar",
        0,
        {
            "a": _entry(True, [0.9, 0.5, 0.1], lls, {0: "failure", 1: "success"}),
            "b": _entry(False, [0.1, 0.5, 0.9], lls, {0: "failure", 1: "failure", 2: "failure"}),
        },
    )
    _, quality = compare([_results([record])], "a", "b")
    overall = quality[-1]
    assert overall.group == "all" and overall.paired
    assert (overall.simulated_twice, overall.relabelled) == (2, 1)
    assert overall.lifted == (1, 1)  # candidate 1 takes a's label, success, for both
    text = compare_markdown([_results([record])], "a", "b")
    assert "Simulated by both: 2 candidates; the two labels differ for 1 (50.0 %)" in text


def test_unpaired_when_the_candidates_differ():
    records = [
        _record(
            "similar",
            0,
            {
                "a": _entry(True, [0.9, 0.2], [-1.0, -2.0], {0: "success", 1: "failure"}),
                "b": _entry(False, [0.3, 0.6], [None, None], {0: "success", 1: "failure"}),
            },
        )
    ]
    no_view = _record("similar", 1, {"a": {}, "b": {}})
    _, quality = compare([_results([*records, no_view])], "a", "b")
    assert not quality[0].paired
    assert quality[0].auroc == (1.0, 0.0)
    assert "each method's own candidates" in compare_markdown([_results(records)], "a", "b")


def test_compare_refuses_methods_that_never_ran_together_or_unknown_variants():
    records = [_record("similar", 0, {"a": _entry(True, [0.5], [-1.0], {})})]
    with pytest.raises(ValueError, match="ran both"):
        compare([_results(records)], "a", "b")
    both = [_record("similar", 0, {m: _entry(True, [0.5], [-1.0], {}) for m in ("a", "b")})]
    with pytest.raises(ValueError, match="eps=0.3"):
        compare([_results(both)], "a", "b", ("eps=0.3", "default"))


def _one_method_run(lifted, trial):
    """Method "m" on two similar trials (the same scenes in every run), ``lifted`` per trial."""
    records = [
        _record("similar", t, {"m": _entry(ok, [0.5, 0.4], [-1.0, -2.0], {0: "success"})})
        for t, ok in enumerate(lifted)
    ]
    return _results(records, methods=("m",), trial=trial)


def test_runs_of_other_physics_are_not_merged_but_compared_across_runs():
    default = {"friction": 0.8, "lift_time_s": 0.5}
    slower = {"friction": 0.8, "lift_time_s": 2.0}
    base, other = _one_method_run([True, False], default), _one_method_run([True, True], slower)
    assert physics_differences([base, other]) == ["lift_time_s"]
    assert physics_differences([base, _one_method_run([False, False], default)]) == []
    with pytest.raises(InvalidInput, match="lift_time_s.*--across-runs"):
        merge([base, other])
    with pytest.raises(InvalidInput, match="settings.trial"):
        compare([base, other], "m", "m")
    runs, label = across_runs(base, other, "m", "m")
    assert label == "m (run 2)"
    assert base["method_order"] == ["m"] and "m (run 2)" not in base["records"][0]["methods"]
    rates, _ = compare(runs, "m", label, across_physics=True)
    overall = rates[-1]
    assert (overall.a.successes, overall.b.successes, overall.a_only, overall.b_only) == (
        1,
        2,
        0,
        1,
    )
    with pytest.raises(ValueError, match="second results have no method 'x'"):
        across_runs(base, other, "m", "x")


def test_cli_reproduces_the_documented_lvm4_against_lvm3_test(tmp_path, capsys):
    """docs/evaluation.md: lvm/4 against lvm/3 at its ε 0.9 on the novel split, 39 won and
    20 lost trials, McNemar p = 0.018."""
    out = tmp_path / "compare.md"
    args = [
        "eval-sim",
        "compare",
        str(RESULTS / "eval_v3_t20.json.gz"),
        str(RESULTS / "eval_v4_t20.json.gz"),
        "--method",
        "ffhflow-lvm@4",
        "--method",
        "ffhflow-lvm",
    ]
    assert main([*args, "--variant", "default", "--variant", "eps=0.9", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert out.read_text() == text
    assert "| novel (split) | 400 | 18.5 % | 13.8 % | 39 | 20 | 0.0183 |" in text
    assert "(paired: the same candidates)" in text
    assert main([*args, "--variant", "default"]) == 2
    assert main(args[:6]) == 2  # one method
    assert main([*args[:-1], "nonexistent"]) == 2


def _committed(*names):
    """The committed results files ``results/NAME``, loaded."""
    from service.evaluation.runner import load_results

    return [load_results(RESULTS / name) for name in names]


def _counts(rows, group):
    """(a's successes, b's successes, only a lifted, only b lifted) of one group's row."""
    row = next(r for r in rows if r.group == group)
    return (row.a.successes, row.b.successes, row.a_only, row.b_only)


def test_the_documented_lvm5_candidate_numbers():
    """docs/evaluation.md "Candidate lvm/5": paired AUROC 0.690 vs 0.650 on 3,516 candidates,
    similar 36.2 % vs 32.1 % (40 won, 30 lost)."""
    from service.evaluation.runner import load_results

    results = [load_results(RESULTS / f"eval_v{v}_t20.json.gz") for v in (4, 5)]
    rates, quality = compare(results, "ffhflow-lvm@5", "ffhflow-lvm@4")
    assert _counts(rates, "similar") == (87, 77, 40, 30)
    overall = next(q for q in quality if q.group == "all")
    assert overall.paired and overall.candidates == (3516, 3516)
    assert round(overall.auroc[0], 3) == 0.690 and round(overall.auroc[1], 3) == 0.650


def test_the_documented_grasp_temperature_numbers():
    """docs/evaluation.md "Sampling temperature": lvm/7 (lvm/4 at grasp temperature 0.5)
    against lvm/4 on the same 640 scenes, and the similar-only sweep that chose 0.5."""
    from service.evaluation.runner import load_results

    v4, v7 = (load_results(RESULTS / f"eval_v{v}_t20.json.gz") for v in (4, 7))
    rates, _ = compare([v4, v7], "ffhflow-lvm@7", "ffhflow-lvm@4")
    expected = {"similar": (98, 77, 43, 22), "novel (split)": (89, 74, 60, 45)}
    expected["all"] = (187, 151, 103, 67)
    for group, counts in expected.items():
        assert _counts(rates, group) == counts, group
    assert round(next(r for r in rates if r.group == "all").p_value, 4) == 0.0071
    # the sweep on similar: grasp temperature 0.3, 0.7, and prior 0.7 with grasp 0.5
    for version, successes in ((8, 85), (9, 83), (10, 78)):
        sweep = load_results(RESULTS / f"eval_v{version}_similar_t20.json.gz")
        rows, _ = compare([v4, sweep], f"ffhflow-lvm@{version}", "ffhflow-lvm@4")
        similar = next(r for r in rows if r.group == "similar")
        assert (similar.a.successes, similar.a.trials) == (successes, 240), version


def test_the_documented_cooled_baseline_numbers():
    """docs/evaluation.md "The same trick for the baselines": the cVAE at latent temperature
    0.5 against the shipped cVAE and against lvm/7."""
    from service.evaluation.runner import load_results

    v3, v7, cvae2 = (
        load_results(RESULTS / name)
        for name in ("eval_v3_t20.json.gz", "eval_v7_t20.json.gz", "eval_cvae2_t20.json.gz")
    )
    rows, _ = compare([v3, cvae2], "ffhnet-cvae@2", "ffhnet-cvae")
    assert _counts(rows, "novel") == (13, 47, 10, 44)
    rows, _ = compare([v7, cvae2], "ffhflow-lvm@7", "ffhnet-cvae@2")
    assert _counts(rows, "novel (split)") == (89, 60, 71, 42)


def test_the_documented_fresh_scene_confirmation():
    """docs/evaluation.md "Sampling temperature": lvm/7 against lvm/4 on similar scenes of
    seed 1 (not used to choose the temperature), 35.0 % vs 26.2 %, 54 won and 33 lost."""
    from service.evaluation.runner import load_results

    results = load_results(RESULTS / "eval_v4_v7_seed1_similar_t20.json.gz")
    assert results["settings"]["seed"] == 1
    rows, _ = compare([results], "ffhflow-lvm@7", "ffhflow-lvm@4")
    assert _counts(rows, "similar") == (84, 63, 54, 33)
    assert round(next(r for r in rows if r.group == "similar").p_value, 3) == 0.031


def test_the_documented_robust_label_candidate_numbers():
    """docs/evaluation.md "Robust labels": the lvm retrained on the successes whose two
    perturbed copies both lift, at grasp temperature 0.5 (v12) against lvm/7 on the same 640
    scenes, at 1.0 (v11) against lvm/4 on similar (exactly equal, 45 won and 45 lost), and the
    fresh YCB scenes where v12's apparent YCB gain is a tie."""
    from service.evaluation.runner import load_results

    v4, v7, v11, v12 = (
        load_results(RESULTS / name)
        for name in (
            "eval_v4_t20.json.gz",
            "eval_v7_t20.json.gz",
            "eval_v11_similar_t20.json.gz",
            "eval_v12_t20.json.gz",
        )
    )
    rows, _ = compare([v7, v12], "ffhflow-lvm@12", "ffhflow-lvm@7")
    expected = {
        "similar": (87, 98, 33, 44),
        "novel": (23, 38, 18, 33),
        "ycb": (64, 51, 29, 16),
        "novel (split)": (87, 89, 47, 49),
        "all": (174, 187, 80, 93),
    }
    for group, counts in expected.items():
        assert _counts(rows, group) == counts, group
    assert round(next(r for r in rows if r.group == "novel").p_value, 4) == 0.0489
    rows, _ = compare([v4, v11], "ffhflow-lvm@11", "ffhflow-lvm@4")
    assert _counts(rows, "similar") == (77, 77, 45, 45)
    # at its own grasp temperature 0.7 (v13), still below lvm/7 on similar
    v13 = load_results(RESULTS / "eval_v13_similar_t20.json.gz")
    rows, _ = compare([v7, v13], "ffhflow-lvm@13", "ffhflow-lvm@7")
    assert _counts(rows, "similar") == (92, 98, 37, 43)
    # the YCB gain does not repeat on fresh scenes (seed 1): a tie
    fresh = load_results(RESULTS / "eval_v7_v12_seed1_ycb_t20.json.gz")
    assert fresh["settings"]["seed"] == 1
    rows, _ = compare([fresh], "ffhflow-lvm@12", "ffhflow-lvm@7")
    assert _counts(rows, "ycb") == (56, 56, 27, 27)


def test_the_documented_physics_sensitivity_numbers():
    """docs/evaluation.md "Is it the simulator?": lvm/7 on the similar scenes of eval_v7 under
    other lift tests (one setting at a time, then all five), trial by trial against the
    default lift test; trials whose scene differs (the object settles elsewhere) drop out."""
    from service.evaluation.runner import load_results

    base = load_results(RESULTS / "eval_v7_t20.json.gz")
    expected = {  # variant: (trials, default lifted, variant lifted, only default, only variant)
        "friction_1.0": (223, 95, 110, 16, 31),
        "lift_2s": (240, 98, 94, 11, 7),
        "iter_100": (237, 97, 106, 11, 20),
        "spin_0.006": (238, 96, 99, 9, 12),
        "generous": (227, 94, 143, 13, 62),
    }
    for variant, counts in expected.items():
        other = load_results(RESULTS / f"eval_v7_physics_{variant}_similar_t20.json.gz")
        assert other["settings"]["trial"] != base["settings"]["trial"], variant
        runs, label = across_runs(base, other, "ffhflow-lvm@7", "ffhflow-lvm@7")
        rows, _ = compare(runs, "ffhflow-lvm@7", label, across_physics=True)
        row = next(r for r in rows if r.group == "similar")
        assert (row.a.trials, *_counts(rows, "similar")) == counts, variant
    generous = load_results(RESULTS / "eval_v7_physics_generous_similar_t20.json.gz")
    assert generous["settings"]["trial"] == {
        **base["settings"]["trial"],
        "friction": 1.2,
        "spinning_friction_m": 0.006,
        "solver_iterations": 100,
        "lift_time_s": 2.0,
        "squeeze_time_s": 0.3,
    }


def test_the_documented_ranking_headroom_numbers():
    """docs/evaluation.md "Is it the ranking?": lvm/7 on the 640 scenes with every
    collision-free sample simulated (--label-free): the served outcomes are eval_v7's, trial
    by trial; a lifting sample exists in 82.5 / 40.0 / 68.8 % of the trials; the evaluator
    separates the samples at AUROC 0.544 on similar."""
    from benchmarks.ranking_headroom import random_rate
    from service.evaluation.report import success_rate
    from service.evaluation.runner import load_results

    base = load_results(RESULTS / "eval_v7_t20.json.gz")
    labelled = load_results(RESULTS / "eval_v7_oracle_t20.json.gz")
    assert (
        labelled["settings"]["label_free"]
        and labelled["settings"]["trial"] == (base["settings"]["trial"])
    )
    method = "ffhflow-lvm@7"
    runs, label = across_runs(base, labelled, method, method)
    rows, quality = compare(runs, method, label)  # the same lift test: no across_physics
    assert all(r.a_only == r.b_only == 0 for r in rows)
    similar = next(q for q in quality if q.group == "similar")
    assert similar.paired and similar.candidates[0] == 6289
    assert round(similar.auroc[1], 3) == 0.544
    expected = {"similar": (198, 240, 24.6), "novel": (96, 240, 6.7), "ycb": (110, 160, 19.8)}
    for set_name, (lifted, trials, random) in expected.items():
        records = [r for r in labelled["records"] if r["set"] == set_name]
        rate = success_rate(records, method, "oracle")
        assert (rate.successes, rate.trials) == (lifted, trials), set_name
        entries = [r.get("methods", {}).get(method, {}) for r in records]
        assert round(random_rate(entries), 1) == random, set_name


def test_the_documented_generous_lift_test_table():
    """docs/evaluation.md "Is it the simulator?": the three generators on the 640 scenes
    under the generous lift test, and lvm/7 equal to the similar-only generous run."""
    from service.evaluation.report import success_rate
    from service.evaluation.runner import load_results

    generous = load_results(RESULTS / "eval_generous_t20.json.gz")
    assert generous["settings"]["trial"]["friction"] == 1.2
    expected = {  # method: lifted on similar, novel, ycb, novel split (of 240, 240, 160, 400)
        "heuristic": (97, 54, 56, 110),
        "ffhflow-lvm@7": (149, 61, 80, 141),
        "ffhnet-cvae": (151, 76, 81, 157),
    }
    records = generous["records"]
    for method, counts in expected.items():
        groups = [[r for r in records if r["set"] == s] for s in ("similar", "novel", "ycb")]
        groups.append([r for r in records if r["split"] == "novel"])
        assert tuple(success_rate(g, method).successes for g in groups) == counts, method
    similar_only = load_results(RESULTS / "eval_v7_physics_generous_similar_t20.json.gz")
    runs, label = across_runs(generous, similar_only, "ffhflow-lvm@7", "ffhflow-lvm@7")
    rows, _ = compare(runs, "ffhflow-lvm@7", label)
    assert _counts(rows, "similar") == (149, 149, 0, 0)


def test_the_documented_generous_headroom_numbers():
    """docs/evaluation.md "Is it the ranking?": under the generous lift test lvm/7's samples
    hold a lifting grasp in 91.2 % of the similar trials; its evaluator ranks them at chance."""
    from service.evaluation.report import success_rate
    from service.evaluation.runner import load_results

    generous = load_results(RESULTS / "eval_generous_t20.json.gz")
    labelled = load_results(RESULTS / "eval_v7_oracle_generous_similar_t20.json.gz")
    assert labelled["settings"]["trial"] == generous["settings"]["trial"]
    rate = success_rate(labelled["records"], "ffhflow-lvm@7", "oracle")
    assert (rate.successes, rate.trials) == (219, 240)
    runs, label = across_runs(generous, labelled, "ffhflow-lvm@7", "ffhflow-lvm@7")
    rows, quality = compare(runs, "ffhflow-lvm@7", label)
    assert _counts(rows, "similar") == (149, 149, 0, 0)
    similar = next(q for q in quality if q.group == "similar")
    assert similar.lifted[1] == 3022 and round(similar.auroc[1], 3) == 0.498


def test_the_documented_onpolicy_only_evaluator_numbers():
    """docs/evaluation.md "An evaluator of lvm/7's own samples": candidates 14 (pose) and 15
    (pose and joints), trained on lvm/7's simulated samples only, against lvm/7 on the same
    640 scenes, with every collision-free sample labelled by the label-free run: a better
    AUROC on similar, no better served grasp; about 2 % of the grasps simulated twice
    change their label."""
    from service.evaluation.runner import load_results

    oracle, candidates = (
        load_results(RESULTS / name)
        for name in ("eval_v7_oracle_t20.json.gz", "eval_v14_v15_t20.json.gz")
    )
    expected = {  # version: similar, all (counts), p over all, similar AUROCs, relabelled / twice
        14: ((85, 98, 32, 45), (157, 187, 61, 91), 0.018, (0.636, 0.544), (48, 2539)),
        15: ((97, 98, 36, 37), (182, 187, 76, 81), 0.75, (0.629, 0.543), (39, 2455)),
    }
    for version, (similar, overall, p_all, aurocs, relabelled) in expected.items():
        rates, quality = compare([oracle, candidates], f"ffhflow-lvm@{version}", "ffhflow-lvm@7")
        assert _counts(rates, "similar") == similar, version
        assert _counts(rates, "all") == overall, version
        assert round(next(r for r in rates if r.group == "all").p_value, 3) == p_all, version
        q = {x.group: x for x in quality}
        assert q["similar"].paired and q["similar"].candidates == (6289, 6289)
        assert tuple(round(a, 3) for a in q["similar"].auroc) == aurocs, version
        assert (q["all"].relabelled, q["all"].simulated_twice) == relabelled, version


def test_the_documented_closing_check_numbers():
    """docs/evaluation.md "The closing check": lvm/8 (lvm/7 + the check) against lvm/7 on the
    same 640 scenes, and the cVAE with the same check (candidate 3) against the plain cVAE."""
    v3, oracle, v8, cvae3 = _committed(
        "eval_v3_t20.json.gz",
        "eval_v7_oracle_t20.json.gz",
        "eval_v8_t20.json.gz",
        "eval_cvae3_closing_t20.json.gz",
    )
    rates, quality = compare([oracle, v8], "ffhflow-lvm@8", "ffhflow-lvm@7")
    assert _counts(rates, "similar") == (107, 98, 16, 7)  # 44.6 % against 40.8 %
    by_group = {r.group: r for r in rates}
    assert (by_group["novel (split)"].a_only, by_group["novel (split)"].b_only) == (23, 8)
    assert round(by_group["novel (split)"].p_value, 3) == 0.011
    assert _counts(rates, "all") == (211, 187, 39, 15)
    assert round(by_group["all"].p_value, 4) == 0.0015
    q = {x.group: x for x in quality}
    assert (q["all"].relabelled, q["all"].simulated_twice) == (8, 3478)
    rates, _ = compare([v3, cvae3], "ffhnet-cvae@3", "ffhnet-cvae")
    assert _counts(rates, "similar") == (115, 111, 13, 9)  # 47.9 % against 46.2 %
    rates, _ = compare([v3, v8], "ffhflow-lvm@8", "ffhnet-cvae")
    assert _counts(rates, "similar") == (107, 111, 46, 50)
    by_group = {r.group: r for r in rates}
    assert (by_group["novel (split)"].a_only, by_group["novel (split)"].b_only) == (79, 60)


def test_the_documented_closing_check_temperature_numbers():
    """docs/evaluation.md "The closing check": lvm/8 at grasp temperature 0.3 (16) and 0.7
    (17) on similar, against lvm/8 at 0.5."""
    v8, sweep = _committed("eval_v8_t20.json.gz", "eval_v16_v17_similar_t20.json.gz")
    for version, counts in ((16, (102, 107, 28, 33)), (17, (101, 107, 28, 34))):
        rates, _ = compare([v8, sweep], f"ffhflow-lvm@{version}", "ffhflow-lvm@8")
        assert _counts(rates, "similar") == counts, version


def test_the_documented_view_ranker_numbers():
    """docs/evaluation.md "The view ranker": lvm/9 (lvm/8 + the view ranker) against lvm/8
    on the same 640 scenes, and against the plain cVAE and the cVAE with the closing check."""
    v3, v8, v9, cvae3 = _committed(
        "eval_v3_t20.json.gz",
        "eval_v8_t20.json.gz",
        "eval_v9_t20.json.gz",
        "eval_cvae3_closing_t20.json.gz",
    )
    rates, quality = compare([v8, v9], "ffhflow-lvm@9", "ffhflow-lvm@8")
    assert _counts(rates, "similar") == (144, 107, 61, 24)  # 60.0 % against 44.6 %
    by_group = {r.group: r for r in rates}
    assert (by_group["ycb"].a_only, by_group["ycb"].b_only) == (35, 11)
    assert (by_group["novel (split)"].a_only, by_group["novel (split)"].b_only) == (50, 27)
    assert _counts(rates, "all") == (271, 211, 111, 51)
    assert by_group["all"].p_value < 1e-5
    q = {x.group: x for x in quality}
    assert (q["all"].relabelled, q["all"].simulated_twice) == (7, 2400)
    rates, _ = compare([v3, v9], "ffhflow-lvm@9", "ffhnet-cvae")
    assert _counts(rates, "similar") == (144, 111, 64, 31)  # 60.0 % against 46.2 %
    by_group = {r.group: r for r in rates}
    assert (by_group["novel (split)"].a_only, by_group["novel (split)"].b_only) == (101, 59)
    rates, _ = compare([cvae3, v9], "ffhflow-lvm@9", "ffhnet-cvae@3")
    assert _counts(rates, "similar") == (144, 115, 58, 29)


def test_the_documented_ranked_cvae_numbers():
    """docs/evaluation.md "The view ranker": the cVAE with its own view ranker (ffhnet-cvae/4)
    against the plain cVAE and against lvm/9, on the same 640 scenes."""
    v3, v9, cvae4 = _committed(
        "eval_v3_t20.json.gz", "eval_v9_t20.json.gz", "eval_cvae4_view_ranker_t20.json.gz"
    )
    rates, _ = compare([v3, cvae4], "ffhnet-cvae@4", "ffhnet-cvae")
    assert _counts(rates, "similar") == (147, 111, 65, 29)  # 61.3 % against 46.2 %
    assert _counts(rates, "novel (split)")[:2] == (149, 85)  # 37.2 % against 21.2 %
    rates, _ = compare([cvae4, v9], "ffhflow-lvm@9", "ffhnet-cvae@4")
    assert _counts(rates, "similar") == (144, 147, 38, 41)
    by_group = {r.group: r for r in rates}
    assert (by_group["novel (split)"].a_only, by_group["novel (split)"].b_only) == (57, 79)
    assert round(by_group["novel (split)"].p_value, 3) == 0.071


def test_the_documented_backoff_numbers():
    """docs/evaluation.md "Back-off": the cap chosen on train scenes (1 cm: 75.0 % against
    lvm/12's 64.5 %, 24 won and 3 lost), then lvm/13 against lvm/12 on the 640 benchmark
    scenes (merged across the two runs) and level with cVAE/8 on the held-out sets."""
    from service.evaluation.runner import load_results

    select = load_results(RESULTS / "backoff_train_select_seed12.json.gz")
    assert select["settings"]["seed"] == 12
    rows, _ = compare([select], "ffhflow-lvm@15", "ffhflow-lvm@12")
    assert _counts(rows, "train") == (150, 129, 24, 3)
    before = load_results(RESULTS / "eval_lvm12_cvae7_t20.json.gz")
    after = load_results(RESULTS / "eval_lvm13_cvae8_t20.json.gz")
    rows, _ = compare([before, after], "ffhflow-lvm@13", "ffhflow-lvm@12")
    expected = {
        "similar": (173, 167, 22, 16),
        "novel": (55, 45, 25, 15),
        "ycb": (103, 90, 21, 8),
        "novel (split)": (158, 135, 46, 23),
        "all": (331, 302, 68, 39),
    }
    for group, counts in expected.items():
        assert _counts(rows, group) == counts, group
    assert round(next(r for r in rows if r.group == "all").p_value, 4) == 0.0065
    rows, _ = compare([after], "ffhflow-lvm@13", "ffhnet-cvae@8")
    assert _counts(rows, "novel (split)") == (158, 158, 64, 64)
