"""Export: tiny models trained for a few steps here, exported, and run in onnxruntime.

onnxruntime must match the (unfolded, unsplit) torch models within 1e-4 (plus 1e-5 relative
for log-densities of large magnitude) at two batch sizes, with a broadcast and a per-row
context; no graph may hold a random operator; the manifest's checksums must match the files.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
ort = pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

from service.geometry.bps import load_basis, make_basis, sha256_file  # noqa: E402
from service.pipeline import decoding as dec  # noqa: E402
from service.training import config as cfg  # noqa: E402
from service.training import export as ex  # noqa: E402
from service.training import export_cli  # noqa: E402
from service.training import models as mdl  # noqa: E402
from service.training import representation as rep  # noqa: E402

pytestmark = pytest.mark.train

M = 48
BATCHES = (3, 11)
TINY_FLOW = cfg.FlowConfig(num_blocks=2, width=16, num_residual_blocks=1)
TINY_EXTRACTOR = cfg.ExtractorConfig(bps_size=M, hidden=32, inner=16, feature_dim=8)


def training_batch(n: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    bps = 0.05 + 0.15 * torch.rand(n, M, generator=g)
    euler = (torch.rand(n, 3, generator=g) - 0.5) * torch.tensor([6.0, 3.0, 6.0])
    translations = (torch.rand(n, 3, generator=g) - 0.5) * 0.3
    joints = torch.rand(n, 15, generator=g) * 0.8
    return bps, euler, translations, joints


def train(model, loss_fn, steps: int = 5):
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.train()
    for step in range(steps):
        optimizer.zero_grad()
        loss_fn(step)["loss"].backward()
        optimizer.step()
    return model.eval()


def assert_parity(want, have):
    want = want.detach().numpy() if isinstance(want, torch.Tensor) else want
    assert want.shape == have.shape
    assert ex.parity_error(want, have) <= 1.0, np.abs(want - have).max()


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """Train tiny lvm / cnf / cvae / evaluator models, export them, return paths and models."""
    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("store")
    basis = make_basis(M, seed=5)
    bps, euler, t, joints = training_batch(64, 0)
    meta = {"data_id": "random-tensors", "data_commit": "none", "code_commit": "test"}

    lvm = mdl.FFHFlowLVM(
        cfg.LVMConfig(
            size="tiny",
            extractor=TINY_EXTRACTOR,
            latent_dim=6,
            prior_flow=TINY_FLOW,
            grasp_flow=TINY_FLOW,
            posterior=cfg.PosteriorConfig(hidden=32, inner=16, out=8),
        )
    )
    vector = rep.vector_from_pose(euler, t, joints, lvm.param)
    train(lvm, lambda s: lvm.losses(bps, vector, step=s))
    cnf = mdl.FFHFlowCNF(cfg.CNFConfig(size="tiny", extractor=TINY_EXTRACTOR, flow=TINY_FLOW))
    train(cnf, lambda s: cnf.losses(bps, vector))
    cvae = mdl.CVAE(cfg.CVAEConfig(size="tiny", bps_size=M, hidden=32, inner=16))
    rotations = rep.euler_sxyz_to_matrix(euler)
    train(cvae, lambda s: cvae.losses(bps, rotations, t, joints))
    evaluator = mdl.Evaluator(cfg.EvaluatorConfig(size="tiny", bps_size=M, hidden=32, inner=16))
    pose = mdl.grasp_features(rotations, t)
    labels = (torch.arange(64) % 2).float()
    train(evaluator, lambda s: evaluator.losses(bps, pose, labels))

    paths = {}
    for name, model in [("lvm", lvm), ("cnf", cnf), ("cvae", cvae), ("evaluator", evaluator)]:
        paths[name] = mdl.save_checkpoint(
            root / f"{name}.pt", model, basis=basis, step=5, metadata=meta
        )
    out = {}
    for name in ("lvm", "cnf", "cvae"):
        out[name] = root / "model_store" / f"tiny-{name}" / "1"
        ex.export_model(paths[name], out[name], evaluator_checkpoint=paths["evaluator"])
    return {
        "models": {"lvm": lvm, "cnf": cnf, "cvae": cvae, "evaluator": evaluator},
        "checkpoints": paths,
        "dirs": out,
        "basis": basis,
        "root": root,
    }


def session(directory, name):
    # one thread, no spin-waiting: idle sessions must not steal the cores from later tests
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(
        str(directory / f"{name}.onnx"), options, providers=["CPUExecutionProvider"]
    )


def cloud(seed: int = 9):
    return 0.05 + 0.15 * torch.rand(1, M, generator=torch.Generator().manual_seed(seed))


def noise(n: int, d: int, seed: int):
    return torch.randn(n, d, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("n", BATCHES)
def test_lvm_graphs_match_torch(store, n):
    model = store["models"]["lvm"]
    directory = store["dirs"]["lvm"]
    bps = cloud()
    with torch.no_grad():
        feature = model.extractor(bps)
        prior_noise, grasp_noise = noise(n, 6, 1), noise(n, 136, 2)
        z, log_pz = model.prior_flow.sample_from_noise(prior_noise, feature.expand(n, -1))
        g, log_pg = model.grasp_flow.sample_from_noise(grasp_noise, z)
        reference = model.sample_from_noise(bps, prior_noise[None], grasp_noise[None])

    (ort_feature,) = session(directory, "encoder").run(None, {"bps": bps.numpy()})
    assert_parity(feature, ort_feature)
    prior = session(directory, "prior_sample")
    ort_z, ort_log_pz = prior.run(None, {"context": ort_feature, "noise": prior_noise.numpy()})
    assert_parity(z, ort_z)
    assert_parity(log_pz, ort_log_pz)
    # one context row per sample gives the same as the broadcast row
    tiled = prior.run(None, {"context": np.repeat(ort_feature, n, 0), "noise": prior_noise.numpy()})
    assert_parity(z, tiled[0])
    ort_g, ort_log_pg = session(directory, "grasp_sample").run(
        None, {"context": ort_z, "noise": grasp_noise.numpy()}
    )
    assert_parity(g, ort_g)
    assert_parity(log_pg, ort_log_pg)
    assert_parity(reference.flow[0], ort_g)
    assert_parity(reference.log_prob_latent[0], ort_log_pz)

    # density of given grasps (numpy-encoded, as the server does) under a latent
    grasps = dec.decode_grasps(ort_g, model.param)
    encoded = dec.encode_grasps(grasps, model.param)
    density = session(directory, "grasp_log_prob")
    (ort_density,) = density.run(None, {"context": ort_z, "grasp": encoded})
    with torch.no_grad():
        assert_parity(model.grasp_flow.log_prob(torch.from_numpy(encoded), z), ort_density)
    (own,) = density.run(None, {"context": ort_z, "grasp": ort_g})
    assert_parity(log_pg, own)


@pytest.mark.parametrize("name", ["lvm", "cnf", "cvae"])
@pytest.mark.parametrize("n", BATCHES)
def test_evaluator_graph_matches_the_unsplit_torch_evaluator(store, name, n):
    evaluator = store["models"]["evaluator"]
    bps = cloud(3)
    rng = np.random.default_rng(n)
    rotations = torch.from_numpy(
        dec.rot.euler_sxyz_to_matrix(rng.uniform(-1.5, 1.5, (n, 3)))
    ).float()
    pose = mdl.grasp_features(rotations, torch.from_numpy(rng.uniform(-0.1, 0.1, (n, 3))).float())
    (probability,) = session(store["dirs"][name], "evaluator").run(
        None, {"bps": bps.numpy(), "pose": pose.numpy()}
    )
    assert_parity(evaluator.predict(bps, pose), probability)


@pytest.mark.parametrize("n", BATCHES)
def test_cnf_graphs_match_torch(store, n):
    model = store["models"]["cnf"]
    directory = store["dirs"]["cnf"]
    bps = cloud()
    grasp_noise = noise(n, 22, 4)
    with torch.no_grad():
        reference = model.sample_from_noise(bps, grasp_noise[None])
    (feature,) = session(directory, "encoder").run(None, {"bps": bps.numpy()})
    g, log_pg = session(directory, "grasp_sample").run(
        None, {"context": feature, "noise": grasp_noise.numpy()}
    )
    assert_parity(reference.flow[0], g)
    assert_parity(reference.log_prob_grasp[0], log_pg)
    (density,) = session(directory, "grasp_log_prob").run(None, {"context": feature, "grasp": g})
    assert_parity(reference.log_prob_grasp[0], density)


@pytest.mark.parametrize("n", BATCHES)
def test_cvae_graph_matches_torch(store, n):
    model = store["models"]["cvae"]
    bps = cloud()
    z = noise(n, 5, 6)
    with torch.no_grad():
        reference = model.sample_from_noise(bps, z[None])
    rotation, translation, joints = session(store["dirs"]["cvae"], "cvae_sample").run(
        None, {"bps": bps.numpy(), "noise": z.numpy()}
    )
    assert_parity(reference.rotations[0], rotation)
    assert_parity(reference.translations[0], translation)
    assert_parity(reference.joints[0], joints)


def test_no_random_operators_in_any_graph(store):
    graphs = [p for d in store["dirs"].values() for p in d.glob("*.onnx")]
    assert len(graphs) == 5 + 4 + 2  # each with the evaluator
    for path in graphs:
        assert not ex.graph_operators(path) & ex.RANDOM_OPS, path


@pytest.mark.parametrize("name", ["lvm", "cnf", "cvae"])
def test_manifest_describes_the_files(store, name):
    directory = store["dirs"][name]
    manifest = json.loads((directory / "manifest.json").read_text())
    files = {p.name for p in directory.iterdir()} - {"manifest.json"}
    assert set(manifest["files"]) == files  # no side files (.onnx.data), nothing unlisted
    for file, digest in manifest["files"].items():
        assert sha256_file(directory / file) == digest
    assert manifest["name"] == f"tiny-{name}" and manifest["version"] == "1"
    assert manifest["exporter"]["opset"] == ex.OPSET
    np.testing.assert_array_equal(
        load_basis(directory / "bps_basis.npy", expected_sha256=manifest["bps"]["sha256"]),
        store["basis"],
    )
    assert manifest["training"] == {
        "data_id": "random-tensors",
        "data_commit": "none",
        "code_commit": "test",
        "placeholder": False,
    }
    assert manifest["ranking"]["placeholder"] is True
    assert manifest["uncertainty"]["placeholder"] is True
    assert manifest["hand"]["id"] == ex.HAND_ID
    for graph in manifest["graphs"].values():
        sess = session(directory, graph["file"].removesuffix(".onnx"))
        for declared, actual in [
            (graph["inputs"], sess.get_inputs()),
            (graph["outputs"], sess.get_outputs()),
        ]:
            assert [t["name"] for t in declared] == [a.name for a in actual]
            assert [t["shape"] for t in declared] == [list(a.shape) for a in actual]
            assert all(a.type == "tensor(float)" for a in actual)
    if name != "cvae":
        param = dec.GraspParameterisation.from_dict(manifest["grasp_parameterisation"])
        assert param == store["models"][name].param
        assert manifest["hand"]["joint_names"] == list(param.joint_names)


def test_cli_exports_and_refuses_to_overwrite(store, capsys):
    parser = argparse.ArgumentParser()
    export_cli.add_arguments(parser)
    out = store["root"] / "model_store" / "cli" / "2"
    argv = [
        str(store["checkpoints"]["lvm"]),
        "--to",
        str(out),
        "--evaluator",
        str(store["checkpoints"]["evaluator"]),
    ]
    assert export_cli.run(parser.parse_args(argv + ["--epsilon", "0.3"])) == 0
    assert "prior_sample" in capsys.readouterr().out
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["ranking"] == {**manifest["ranking"], "epsilon": 0.3, "placeholder": False}
    assert export_cli.run(parser.parse_args(argv)) == 1
    assert export_cli.run(parser.parse_args(argv + ["--force", "--no-verify"])) == 0


def test_evaluator_on_another_basis_is_refused(store, tmp_path):
    other = mdl.save_checkpoint(
        tmp_path / "ev.pt", store["models"]["evaluator"], basis=make_basis(M, seed=99)
    )
    with pytest.raises(ValueError, match="basis"):
        ex.export_model(
            store["checkpoints"]["lvm"], tmp_path / "m" / "1", evaluator_checkpoint=other
        )


def test_bps_voxel_size_travels_into_the_manifest_and_must_match(store, tmp_path):
    lvm, evaluator = store["models"]["lvm"], store["models"]["evaluator"]
    basis = mdl.load_checkpoint(store["checkpoints"]["lvm"]).basis
    voxel = {"bps_voxel_size": 0.005}
    generator = mdl.save_checkpoint(tmp_path / "g.pt", lvm, basis=basis, metadata=voxel)
    matching = mdl.save_checkpoint(tmp_path / "e.pt", evaluator, basis=basis, metadata=voxel)
    manifest = ex.export_model(generator, tmp_path / "v" / "1", evaluator_checkpoint=matching)
    assert manifest["bps"]["voxel_size"] == 0.005
    exact = mdl.save_checkpoint(tmp_path / "x.pt", evaluator, basis=basis)
    with pytest.raises(ValueError, match="voxel size"):
        ex.export_model(generator, tmp_path / "w" / "1", evaluator_checkpoint=exact)


def test_an_evaluator_that_reads_the_joints_exports_and_serves(store, tmp_path):
    """The joints option end to end: 27-wide pose graph, onnxruntime parity with the torch
    evaluator, and the served pipeline feeding it pose + joints in the hand's order."""
    pytest.importorskip("onnxruntime")
    from service.runtime.model_store import ModelStore
    from service.types import EvaluateRequest, GenerateRequest

    torch.manual_seed(1)
    bps, euler, t, joints = training_batch(64, 1)
    config = cfg.EvaluatorConfig(size="tiny", bps_size=M, hidden=32, inner=16, joints=True)
    evaluator = mdl.Evaluator(config)
    rows = torch.cat([mdl.grasp_features(rep.euler_sxyz_to_matrix(euler), t), joints], dim=1)
    labels = (torch.arange(64) % 2).float()
    train(evaluator, lambda s: evaluator.losses(bps, rows, labels))
    path = mdl.save_checkpoint(tmp_path / "ev27.pt", evaluator, basis=store["basis"], step=5)
    out = tmp_path / "store" / "ffhflow-lvm" / "1"
    manifest = ex.export_model(store["checkpoints"]["lvm"], out, evaluator_checkpoint=path)
    assert "joints" in manifest["evaluator_input"]["pose"]
    graph = next(g for g in manifest["graphs"].values() if "probability" in str(g))
    assert "27" in json.dumps(graph)
    (probability,) = session(out, "evaluator").run(
        None, {"bps": cloud(3).numpy(), "pose": rows[:5].numpy()}
    )
    assert_parity(evaluator.predict(cloud(3), rows[:5]), probability)

    served = ModelStore(tmp_path / "store")
    served.load()
    assert served.ready, served.models()
    _, pipeline = served.get("ffhflow-lvm", None)
    assert pipeline.evaluator_reads_joints
    points = (0.04 * np.random.default_rng(0).standard_normal((500, 3))).astype(np.float32)
    result = pipeline.generate(GenerateRequest(points=points, frame_id="c", top_k=4, seed=0))
    centred = result.grasps.transformed(np.eye(4), frame_id="c")
    scored = pipeline.evaluate(EvaluateRequest(points=points, grasps=centred))
    np.testing.assert_allclose(
        scored.evaluator_success_prob, result.scores.evaluator_success_prob, atol=1e-6
    )
    # The joints matter to it: the same poses with other joints score differently.
    opened = dataclasses.replace(centred, joints=np.zeros_like(centred.joints))
    other = pipeline.evaluate(EvaluateRequest(points=points, grasps=opened))
    assert not np.allclose(other.evaluator_success_prob, scored.evaluator_success_prob)


def assert_serves(root, name, version):
    """The store at ``root`` loads and ``name@version`` returns 4 ranked grasps."""
    from service.runtime.model_store import ModelStore
    from service.types import GenerateRequest

    served = ModelStore(root)
    served.load()
    assert served.ready, served.models()
    _, pipeline = served.get(name, version)
    points = (0.04 * np.random.default_rng(0).standard_normal((500, 3))).astype(np.float32)
    request = GenerateRequest(points=points, frame_id="c", top_k=4, seed=0)
    assert len(pipeline.generate(request).grasps) == 4


def exported_source(store, source):
    """The tiny lvm exported with its evaluator at ``source`` (ε 0.7); its manifest."""
    checkpoints = store["checkpoints"]
    ex.export_model(
        checkpoints["lvm"], source, evaluator_checkpoint=checkpoints["evaluator"], epsilon=0.7
    )
    return source, json.loads((source / "manifest.json").read_text())


def test_replacing_the_evaluator_keeps_the_generator_bytes_and_serves(store, tmp_path):
    source, old = exported_source(store, tmp_path / "store" / "ffhflow-lvm" / "1")
    torch.manual_seed(2)
    retrained = mdl.Evaluator(cfg.EvaluatorConfig(size="tiny", bps_size=M, hidden=32, inner=16))
    bps, euler, t, _ = training_batch(64, 2)
    pose = mdl.grasp_features(rep.euler_sxyz_to_matrix(euler), t)
    train(retrained, lambda s: retrained.losses(bps, pose, (torch.arange(64) % 3 == 0).float()))
    meta = {"data_id": "other@1", "data_commit": "c2", "code_commit": "c2"}
    path = mdl.save_checkpoint(tmp_path / "ev2.pt", retrained, basis=store["basis"], metadata=meta)

    parser = argparse.ArgumentParser()
    export_cli.add_arguments(parser)
    out = source.parent / "2"
    argv = [str(path), "--to", str(out), "--generator-from", str(source)]
    assert export_cli.run(parser.parse_args(argv)) == 0
    new = json.loads((out / "manifest.json").read_text())
    for name in ("encoder.onnx", "prior_sample.onnx", "grasp_sample.onnx", ex.BASIS_FILE):
        assert (out / name).read_bytes() == (source / name).read_bytes()
    assert new["files"]["evaluator.onnx"] != old["files"]["evaluator.onnx"]
    assert new["files"]["evaluator.onnx"] == sha256_file(out / "evaluator.onnx")
    assert (new["version"], new["evaluator_training"]["data_id"]) == ("2", "other@1")
    assert new["derived_from"]["version"] == "ffhflow-lvm/1"
    assert new["derived_from"]["manifest_sha256"] == sha256_file(source / "manifest.json")
    assert new["ranking"]["placeholder"] and not old["ranking"]["placeholder"]
    assert (new["uncertainty"], new["model"]) == (old["uncertainty"], old["model"])
    (probability,) = session(out, "evaluator").run(
        None, {"bps": cloud(4).numpy(), "pose": pose[:5].numpy()}
    )
    assert_parity(retrained.predict(cloud(4), pose[:5]), probability)

    assert_serves(tmp_path / "store", "ffhflow-lvm", "2")
    # refused: an existing folder, the source itself, another basis, a corrupt source
    assert export_cli.run(parser.parse_args(argv)) == 1
    with pytest.raises(ValueError, match="must differ"):
        ex.replace_evaluator(path, source, source)
    other = mdl.save_checkpoint(tmp_path / "ev3.pt", retrained, basis=make_basis(M, seed=98))
    with pytest.raises(ValueError, match="basis"):
        ex.replace_evaluator(other, source, source.parent / "3")
    (source / "encoder.onnx").write_bytes(b"broken")
    with pytest.raises(ValueError, match="encoder.onnx does not match"):
        ex.replace_evaluator(path, source, source.parent / "4")


def test_replacing_the_generator_keeps_the_evaluator_bytes_and_serves(store, tmp_path):
    """``export --evaluator-from``: a retrained lvm beside an existing version's evaluator."""
    checkpoints = store["checkpoints"]
    source, old = exported_source(store, tmp_path / "store" / "tiny-lvm" / "1")
    torch.manual_seed(3)
    retrained = mdl.FFHFlowLVM(store["models"]["lvm"].config)
    bps, euler, t, joints = training_batch(64, 3)
    vector = rep.vector_from_pose(euler, t, joints, retrained.param)
    train(retrained, lambda s: retrained.losses(bps, vector, step=s))
    meta = {"data_id": "robust@1", "data_commit": "c3", "code_commit": "c3"}
    path = mdl.save_checkpoint(
        tmp_path / "lvm2.pt", retrained, basis=store["basis"], step=7, metadata=meta
    )

    parser = argparse.ArgumentParser()
    export_cli.add_arguments(parser)
    out = source.parent / "2"
    argv = [str(path), "--to", str(out), "--evaluator-from", str(source)]
    assert export_cli.run(parser.parse_args(argv)) == 0
    new = json.loads((out / "manifest.json").read_text())
    assert (out / "evaluator.onnx").read_bytes() == (source / "evaluator.onnx").read_bytes()
    assert new["files"]["evaluator.onnx"] == old["files"]["evaluator.onnx"]
    assert new["files"]["encoder.onnx"] != old["files"]["encoder.onnx"]
    assert new["files"] == {name: sha256_file(out / name) for name in new["files"]}
    for key in ("evaluator", "evaluator_training", "evaluator_input"):
        assert new[key] == old[key]
    assert new["graphs"]["evaluator"] == old["graphs"]["evaluator"]
    assert (new["version"], new["model"]["step"], new["training"]["data_id"]) == (
        "2",
        7,
        "robust@1",
    )
    assert new["derived_from"] == {
        "version": "tiny-lvm/1",
        "manifest_sha256": sha256_file(source / "manifest.json"),
        "replaced": ["encoder", "grasp_log_prob", "grasp_sample", "prior_sample"],
    }
    # the flows' calibration and ε belonged to the old generator
    assert new["uncertainty"]["placeholder"] and new["ranking"]["placeholder"]
    with torch.no_grad():
        feature = retrained.extractor(cloud(5))
    (ort_feature,) = session(out, "encoder").run(None, {"bps": cloud(5).numpy()})
    assert_parity(feature, ort_feature)

    assert_serves(tmp_path / "store", "tiny-lvm", "2")
    # refused: an existing folder, both sources, an evaluator beside it, the source itself,
    # another model type, another basis, a source without an evaluator, a corrupt source
    assert export_cli.run(parser.parse_args(argv)) == 1
    both = [*argv[:2], str(out.parent / "5"), "--generator-from", str(source), *argv[3:]]
    assert export_cli.run(parser.parse_args(both)) == 1
    extra = [*argv[:2], str(out.parent / "6"), "--evaluator", str(checkpoints["evaluator"])]
    assert export_cli.run(parser.parse_args([*extra, *argv[3:]])) == 1
    assert not (out.parent / "5").exists() and not (out.parent / "6").exists()
    with pytest.raises(ValueError, match="must differ"):
        ex.replace_generator(path, source, source)
    with pytest.raises(ValueError, match="ffhflow-cnf model"):
        ex.replace_generator(checkpoints["cnf"], source, source.parent / "3")
    other = mdl.save_checkpoint(tmp_path / "lvm3.pt", retrained, basis=make_basis(M, seed=98))
    with pytest.raises(ValueError, match="basis"):
        ex.replace_generator(other, source, source.parent / "3")
    bare = tmp_path / "store" / "tiny-lvm" / "7"
    ex.export_model(checkpoints["lvm"], bare)
    with pytest.raises(ValueError, match="no evaluator"):
        ex.replace_generator(path, bare, source.parent / "3")
    assert not (source.parent / "3").exists()
    (source / "evaluator.onnx").write_bytes(b"broken")
    with pytest.raises(ValueError, match="evaluator.onnx does not match"):
        ex.replace_generator(path, source, source.parent / "4")


def test_untrained_flows_are_not_exported(tmp_path):
    model = mdl.FFHFlowCNF(cfg.CNFConfig(extractor=TINY_EXTRACTOR, flow=TINY_FLOW))
    path = mdl.save_checkpoint(tmp_path / "c.pt", model, basis=make_basis(M))
    with pytest.raises(ValueError, match="ActNorm"):
        ex.export_model(path, tmp_path / "m" / "1")
