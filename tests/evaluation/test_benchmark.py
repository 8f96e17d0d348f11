"""The benchmark end to end: a small run (2 objects x 2 trials, heuristic + tiny lvm) on a
folder of objects, its records, determinism across worker counts, resuming, the report and
the frames between the camera and the simulator."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet")
pytest.importorskip("fcl")
pytest.importorskip("onnxruntime")

from service.cli import main  # noqa: E402
from service.errors import InvalidInput  # noqa: E402
from service.evaluation.methods import HeuristicMethod, load_method, method_directory  # noqa: E402
from service.evaluation.objects import resolve_objects  # noqa: E402
from service.evaluation.report import build_report, merge, success_rate  # noqa: E402
from service.evaluation.runner import EvalSettings, load_results, run_benchmark  # noqa: E402
from service.evaluation.scene import build_scene, trial_seeds  # noqa: E402
from service.geometry.render import load_object_mesh  # noqa: E402
from service.sim.trial import TrialSettings  # noqa: E402
from tests.fixtures import LVM_NAME  # noqa: E402

pytestmark = [pytest.mark.sim, pytest.mark.slow]

METHODS = ["heuristic", LVM_NAME]
SETTINGS = EvalSettings(trials=2, label_random=2)


def _strip(value):
    """Records without wall-clock timings (the only non-deterministic fields)."""
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if k != "timing"}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


@pytest.fixture(scope="module")
def small_run(tiny_store, object_folder, tmp_path_factory):
    objects = resolve_objects(str(object_folder))
    out = tmp_path_factory.mktemp("eval_run")
    report = run_benchmark(
        objects, METHODS, model_store=tiny_store, out_dir=out, settings=SETTINGS, workers=1
    )
    return out, report


def test_small_run_records(small_run, object_folder):
    out, report = small_run
    assert not report.failed and len(report.evaluated) == 2
    results = load_results(out)
    assert [o["id"] for o in results["objects"]] == ["YcbFoamBrick", "YcbTennisBall"]
    assert {o["set"] for o in results["objects"]} == {object_folder.name}
    records = results["records"]
    assert [(r["object"], r["trial"]) for r in records] == [
        ("YcbFoamBrick", 0),
        ("YcbFoamBrick", 1),
        ("YcbTennisBall", 0),
        ("YcbTennisBall", 1),
    ]
    for record in records:
        assert record["status"] == "ok" and record["points"] >= 50
        assert set(record["methods"]) == set(METHODS)
        for name, entry in record["methods"].items():
            candidates = entry["candidates"]
            assert all(len(v) == 100 for v in candidates.values())
            for variant in entry["variants"].values():
                assert variant["outcome"] in (
                    "success",
                    "failure",
                    "no_candidate",
                    "no_executable",
                )
                assert variant["success"] == (variant["outcome"] == "success")
                for index in variant["tried"]:
                    assert not candidates["in_collision"][index]
                    assert str(index) in entry["sim"]
                if variant["executed"] is not None:
                    assert entry["sim"][str(variant["executed"])]["label"] != "collision"
                    assert variant["executed"] == variant["tried"][-1]
            assert len(entry["labelled_random"]) == 2
            if name == LVM_NAME:
                assert "eps=0.5" in entry["variants"] and "evaluator+prior" in entry["variants"]
                assert all(v is not None for v in candidates["prior_log_likelihood"])
                assert all(0.0 <= v <= 1.0 for v in candidates["evaluator_prob"])
                mean_prior = np.mean(candidates["prior_log_likelihood"])
                assert mean_prior == pytest.approx(entry["object_log_likelihood"], rel=1e-4)
                # The tiny lvm has no shape bank: its flag comes from the Prior Flow.
                assert entry["shape_distance_m"] is None
                assert entry["ood_source"] in ("prior_flow", "none")
                assert isinstance(entry["out_of_distribution"], bool)
            else:
                assert list(entry["variants"]) == ["default"]
                assert all(v is None for v in candidates["evaluator_prob"])
                assert entry["out_of_distribution"] is None and entry["ood_source"] is None


def test_determinism_across_workers_and_resume(small_run, tiny_store, object_folder, tmp_path):
    out, report = small_run
    objects = resolve_objects(str(object_folder))
    parallel = run_benchmark(
        objects, METHODS, model_store=tiny_store, out_dir=tmp_path, settings=SETTINGS, workers=2
    )
    assert _strip(parallel.results["records"]) == _strip(report.results["records"])
    assert parallel.results["objects"][0]["coverage"] == report.results["objects"][0]["coverage"]
    again = run_benchmark(
        objects, METHODS, model_store=tiny_store, out_dir=tmp_path, settings=SETTINGS, workers=2
    )
    assert again.evaluated == () and set(again.skipped) == {o.id for o in objects}
    assert _strip(again.results["records"]) == _strip(report.results["records"])
    other_seed = run_benchmark(
        objects[:1],
        ["heuristic"],
        model_store=tiny_store,
        out_dir=tmp_path / "seed1",
        settings=SETTINGS.model_copy(update={"seed": 1, "trials": 1}),
    )
    first = report.results["records"][0]["methods"]["heuristic"]["candidates"]
    assert other_seed.results["records"][0]["methods"]["heuristic"]["candidates"] != first


def test_label_free_adds_the_oracle_and_changes_nothing_else(small_run, tiny_store, object_folder):
    _, report = small_run
    objects = resolve_objects(str(object_folder))[:1]
    labelled = run_benchmark(
        objects,
        METHODS,
        model_store=tiny_store,
        out_dir=object_folder.parent / "label_free",
        settings=SETTINGS.model_copy(update={"label_free": True}),
    )
    before = [r for r in report.results["records"] if r["object"] == objects[0].id]
    for old, new in zip(before, labelled.results["records"], strict=True):
        for name, entry in new["methods"].items():
            oracle = entry["variants"].pop("oracle")
            assert entry["variants"] == old["methods"][name]["variants"]
            free = [
                i for i, flagged in enumerate(entry["candidates"]["in_collision"]) if not flagged
            ]
            assert oracle["tried"] == free and all(str(i) in entry["sim"] for i in free)
            lifted = [i for i in free if entry["sim"][str(i)]["label"] == "success"]
            assert oracle["success"] == bool(lifted)
            executable = [i for i in free if entry["sim"][str(i)]["label"] != "collision"]
            assert oracle["executed"] == (lifted or executable or [None])[0]
            assert all(oracle["success"] or not v["success"] for v in entry["variants"].values())


def test_report_and_cli(small_run, tmp_path):
    out, _ = small_run
    assert main(["eval-sim", "report", str(out / "results.json"), "--out", str(tmp_path)]) == 0
    text = (tmp_path / "report.md").read_text()
    for heading in (
        "Success rate per set",
        "Success rate per object",
        "Run time",
        f"Ranking ablation: `{LVM_NAME}`",
        "View uncertainty",
        "Diversity",
    ):
        assert heading in text
    records = load_results(out)["records"]
    rate = success_rate(records, "heuristic")
    assert rate.trials == 4 and rate.cell() in text
    assert (tmp_path / f"view_uncertainty_{LVM_NAME}.png").is_file()
    assert build_report([load_results(out), load_results(out)], tmp_path) == text
    # The committed results are gzipped: the same content reads back through gzip.
    import gzip

    packed = tmp_path / "results.json.gz"
    packed.write_bytes(gzip.compress((out / "results.json").read_bytes()))
    assert load_results(packed) == load_results(out)


def test_a_pinned_version_run_alone_joins_the_earlier_trials(
    small_run, tiny_store, object_folder, tmp_path, capsys
):
    """``NAME@VERSION`` runs one version; the report merges it into an earlier run's trials
    when the scenes are the same, and only then."""
    out, _ = small_run
    pinned = f"{LVM_NAME}@1"
    objects = resolve_objects(str(object_folder))
    alone = run_benchmark(
        objects, [pinned], model_store=tiny_store, out_dir=tmp_path / "a", settings=SETTINGS
    )
    assert alone.results["methods"][pinned]["version"] == "1"
    merged = merge([load_results(out), alone.results])
    assert merged["method_order"] == [*METHODS, pinned]
    for record in merged["records"]:
        assert set(record["methods"]) == {*METHODS, pinned}
        # the same model on the same scene: the very same candidates
        same = record["methods"][pinned]["candidates"], record["methods"][LVM_NAME]["candidates"]
        assert same[0] == same[1]
    assert set(load_results(out)["records"][0]["methods"]) == set(METHODS)  # inputs untouched
    text = build_report([load_results(out), alone.results], tmp_path / "report")
    assert f"`{pinned}`" in text and "– (merged from another run)" in text
    other = run_benchmark(
        objects[:1],
        [pinned],
        model_store=tiny_store,
        out_dir=tmp_path / "b",
        settings=SETTINGS.model_copy(update={"seed": 1}),
    )
    kept = merge([load_results(out), other.results])["records"]
    assert all(set(r["methods"]) == set(METHODS) for r in kept)  # other scenes: not mixed in
    code = main(
        ["eval-sim", "choose-epsilon", str(tmp_path / "a"), "--model", pinned,
         "--model-store", str(tiny_store), "--dry-run"]
    )  # fmt: skip
    # the pinned version resolves; this folder has no "similar" trials to choose ε on
    assert code == 2 and f"no 'similar' trial of '{pinned}'" in capsys.readouterr().err
    code = main(
        ["eval-sim", "choose-epsilon", str(tmp_path / "a"), "--model", f"{LVM_NAME}@7",
         "--model-store", str(tiny_store), "--dry-run"]
    )  # fmt: skip
    assert code == 2 and "no version '7'" in capsys.readouterr().err
    with pytest.raises(InvalidInput, match="no version '7'"):
        method_directory(f"{LVM_NAME}@7", tiny_store)
    with pytest.raises(InvalidInput, match="NAME@VERSION"):
        method_directory("@1", tiny_store)


def test_a_pinned_older_version_loads_beside_a_newer_one(tiny_store, tmp_path):
    import shutil

    store = tmp_path / "store"
    shutil.copytree(tiny_store / LVM_NAME, store / LVM_NAME)
    shutil.copytree(store / LVM_NAME / "1", store / LVM_NAME / "2")
    assert load_method(LVM_NAME, store).directory.name == "2"
    older = load_method(f"{LVM_NAME}@1", store)  # the serving policy would load only 2
    assert older.directory.name == "1" and older.pipeline.kind == "lvm"


def test_cli_rejects_bad_arguments(tiny_store, object_folder, tmp_path, capsys):
    code = main(
        [
            "eval-sim",
            "run",
            "--method",
            "no-such-model",
            "--objects",
            str(object_folder),
            "--model-store",
            str(tiny_store),
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 2 and "no-such-model" in capsys.readouterr().err
    with pytest.raises(InvalidInput, match="neither a split"):
        resolve_objects(str(tmp_path / "missing"))


def test_cli_trial_overrides_reach_the_lift_test(
    small_run, tiny_store, object_folder, tmp_path, capsys
):
    out, _ = small_run
    run = ["eval-sim", "run", "--method", "heuristic", "--objects", str(object_folder)]
    run += ["--model-store", str(tiny_store), "--trials", "2", "--label-random", "2", "--quiet"]
    for bad, named in [("frictionn=1", "frictionn"), ("friction=-1", "friction"), ("x", "--trial")]:
        assert main([*run, "--trial", bad, "--out", str(tmp_path / "bad")]) == 2
        assert named in capsys.readouterr().err
    slow = tmp_path / "slow"
    assert main([*run, "--workers", "1", "--trial", "lift_time_s=1.0", "--out", str(slow)]) == 0
    assert load_results(slow)["settings"]["trial"]["lift_time_s"] == 1.0
    capsys.readouterr()
    # Other physics: not one table, but one method across the two runs, trial by trial.
    assert main(["eval-sim", "report", str(out), str(slow), "--out", str(tmp_path / "r")]) == 2
    assert "lift_time_s" in capsys.readouterr().err
    across = ["eval-sim", "compare", str(out), str(slow), "--method", "heuristic"]
    assert main([*across, "--across-runs"]) == 0
    text = capsys.readouterr().out
    assert "`heuristic` against `heuristic (run 2)`" in text and "| all | 4 |" in text
    assert main([*across, "--method", "heuristic"]) == 2  # without it: refused, other physics


def test_frames_cloud_on_mesh_and_collision_free_grasps_execute(object_folder):
    """The observed cloud, mapped camera -> world -> object, lies on the object's mesh; and
    grasps the pipeline's check calls collision-free mostly start collision-free in the
    simulator (a wrong camera -> object transform puts nearly all of them in collision)."""
    urdf = object_folder / "YcbFoamBrick" / "model.urdf"
    scene = build_scene(
        urdf,
        trial_seeds(0, "YcbFoamBrick", 0),
        trial_settings=TrialSettings(),
        view_settings=SETTINGS.views,
    )
    try:
        T_object_camera = np.linalg.inv(scene.T_world_object) @ scene.T_world_camera
        points = scene.points_camera.astype(np.float64)
        in_object = points @ T_object_camera[:3, :3].T + T_object_camera[:3, 3]
        mesh = load_object_mesh(urdf)
        _, distance, _ = mesh.nearest.on_surface(in_object[::10])
        assert np.percentile(distance, 95) < 0.005
        candidates = HeuristicMethod().generate(
            scene.points_camera, scene.scene_spec(), seed=3, num_samples=100
        )
        free = np.flatnonzero(~candidates.in_collision)[:8]
        assert len(free) >= 3
        results = scene.world.run(scene.to_object(candidates.grasps)[free])
        collided = sum(r.label == "collision" for r in results)
        assert collided <= len(free) // 2
    finally:
        scene.close()


def test_pipeline_method_prior_matches_served_object_uncertainty(tiny_store):
    from service.types import SceneSpec
    from tests.fixtures import sphere_cloud

    method = load_method(LVM_NAME, tiny_store)
    cloud = sphere_cloud(800)
    scene = SceneSpec(
        support_plane_point=np.array([0.0, 0.045, 0.6]),
        support_plane_normal=np.array([0.0, -1.0, 0.0]),
    )
    candidates = method.generate(cloud, scene, seed=5, num_samples=50)
    assert len(candidates) == 50 and candidates.grasps.frame_id == "camera"
    assert np.all(np.isfinite(candidates.prior_log_prob))
    assert math.isclose(
        float(np.mean(candidates.prior_log_prob)), candidates.object_log_likelihood, rel_tol=1e-6
    )
    assert np.all(np.diff(candidates.score) <= 1e-12)  # best first
    again = method.generate(cloud, scene, seed=5, num_samples=50)
    assert np.array_equal(again.prior_log_prob, candidates.prior_log_prob)
    assert json.dumps(candidates.in_collision.tolist())


def test_cvae_runs_through_the_pipeline_ranked_by_the_evaluator(cvae_store):
    from service.evaluation.variants import ranking_variants
    from service.types import SceneSpec
    from tests.evaluation.conftest import CVAE_NAME
    from tests.fixtures import sphere_cloud

    method = load_method(CVAE_NAME, cvae_store)
    assert method.kind == "cvae"
    scene = SceneSpec(
        support_plane_point=np.array([0.0, 0.045, 0.6]),
        support_plane_normal=np.array([0.0, -1.0, 0.0]),
    )
    candidates = method.generate(sphere_cloud(800), scene, seed=2, num_samples=40)
    assert len(candidates) == 40 and candidates.epsilon == 1.0
    assert np.all(np.diff(candidates.evaluator_prob) <= 0.0)  # ranked by the evaluator
    assert np.all(np.isnan(candidates.grasp_log_prob)) and np.all(
        np.isnan(candidates.prior_log_prob)
    )
    names = [
        v.name
        for v in ranking_variants(
            kind=method.kind,
            evaluator_prob=candidates.evaluator_prob,
            grasp_log_prob=candidates.grasp_log_prob,
            prior_log_prob=candidates.prior_log_prob,
            epsilon=candidates.epsilon,
            seed=0,
        )
    ]
    assert names == ["default", "no_ranking", "evaluator"]


def test_resolve_objects_splits_ycb_and_folders(object_folder, tmp_path):
    from service.data.objects import generate_object_set

    ycb = resolve_objects("ycb")
    assert len(ycb) == 8 and {o.split for o in ycb} == {"novel"} and ycb[0].set == "ycb"
    folder = resolve_objects(str(object_folder), limit=1)
    assert [(o.id, o.split, o.family) for o in folder] == [
        ("YcbFoamBrick", object_folder.name, "folder")
    ]
    root = tmp_path / "set"
    generate_object_set(root, counts={"train": 1, "similar": 2, "novel": 1}, seed=0)
    similar = resolve_objects("similar", objects_root=root)
    assert [o.split for o in similar] == ["similar", "similar"] and similar[0].urdf.is_file()
    assert len(resolve_objects(str(root))) == 4  # a folder with a manifest: all its objects
    with pytest.raises(InvalidInput, match="manifest"):
        resolve_objects("novel", objects_root=tmp_path / "nothing")


def test_the_machine_record_names_the_cpu():
    # Labels can differ between CPUs (docs/evaluation.md), so every run records the model.
    from service.evaluation.runner import machine

    record = machine()
    cpuinfo = Path("/proc/cpuinfo")
    if not cpuinfo.is_file():
        assert record["cpu_model"] is None
        return
    names = [line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines()
             if line.startswith("model name")]  # fmt: skip
    assert record["cpu_model"] == (names[0] if names else None)
