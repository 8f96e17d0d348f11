import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from service.data import objects_cli
from service.data.objects import (
    FAMILIES,
    LARGEST_EXTENT_RANGE,
    MASS_RANGE,
    MAX_VISUAL_FACES,
    NOVEL_FAMILIES,
    SCHEMA_VERSION,
    SMALLEST_EXTENT_RANGE,
    TRAIN_FAMILIES,
    build_shape,
    generate_object_set,
    load_manifest,
    make_object,
    object_path,
    sample_params,
    write_manifest,
    ycb_spec,
)
from service.errors import InvalidInput

SMALL_COUNTS = {"train": len(TRAIN_FAMILIES), "similar": len(TRAIN_FAMILIES), "novel": 5}


@pytest.fixture(scope="module")
def small_set(tmp_path_factory, ycb_dir):
    out = tmp_path_factory.mktemp("objects")
    return out, generate_object_set(out, counts=SMALL_COUNTS, seed=7, ycb_dir=ycb_dir)


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.mark.parametrize("family", list(FAMILIES))
def test_family_is_watertight_graspable_and_resting(family):
    for seed in range(20):
        shape = build_shape(family, sample_params(family, np.random.default_rng(seed)))
        mesh = shape.visual
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0, seed
        assert len(mesh.faces) <= MAX_VISUAL_FACES
        extents = np.sort(mesh.extents)
        assert LARGEST_EXTENT_RANGE[0] <= extents[-1] <= LARGEST_EXTENT_RANGE[1], (seed, extents)
        assert SMALLEST_EXTENT_RANGE[0] <= extents[0] <= SMALLEST_EXTENT_RANGE[1], (seed, extents)
        low, high = mesh.bounds
        np.testing.assert_allclose([low[2], low[0] + high[0], low[1] + high[1]], 0.0, atol=1e-9)
        # the convex pieces are closed, convex, and fill the solid (hulls may overshoot a bit)
        assert all(part.is_watertight and part.is_convex for part in shape.parts)
        part_volume = sum(part.volume for part in shape.parts)
        assert 0.999 * mesh.volume <= part_volume <= 1.08 * mesh.volume, seed
        parts_low = np.min([part.bounds[0] for part in shape.parts], axis=0)
        parts_high = np.max([part.bounds[1] for part in shape.parts], axis=0)
        np.testing.assert_allclose(parts_low, low, atol=1e-6)
        np.testing.assert_allclose(parts_high, high, atol=1e-6)


def test_concave_families_have_several_pieces_convex_families_one():
    pieces = {
        family: len(build_shape(family, sample_params(family, np.random.default_rng(0))).parts)
        for family in FAMILIES
    }
    for family in ("mug", "torus", "l_shape", "t_shape", "cross", "bottle", "hammer"):
        assert pieces[family] > 1, family
    for family in ("box", "cylinder", "sphere", "ellipsoid", "capsule", "superquadric", "prism"):
        assert pieces[family] == 1, family


def test_written_files_match_the_manifest(small_set):
    root, manifest = small_set
    generated = [spec for spec in manifest.objects if spec.source == "procedural"]
    assert len(generated) == sum(SMALL_COUNTS.values())
    for spec in generated:
        folder = object_path(root, spec, "urdf").parent
        assert folder == root / spec.split / spec.id
        assert sorted(p.name for p in folder.iterdir()) == [
            "collision.obj",
            "model.urdf",
            "visual.obj",
        ]
        visual = trimesh.load_mesh(object_path(root, spec, "visual"))
        assert visual.is_watertight
        np.testing.assert_allclose(np.sort(visual.extents), np.sort(spec.extents), atol=2e-6)
        shape = build_shape(spec.family, spec.params)
        collision_text = object_path(root, spec, "collision").read_text()
        assert collision_text.count("\no ") == len(shape.parts)
        assert MASS_RANGE[0] <= spec.mass <= MASS_RANGE[1]
        assert spec.density is not None and spec.density > 0
        urdf = object_path(root, spec, "urdf").read_text()
        assert '<lateral_friction value="0.8"/>' in urdf and spec.digest in urdf
        # the recorded seed alone reproduces the parameters
        assert sample_params(spec.family, np.random.default_rng(spec.seed)) == spec.params


def test_same_seed_gives_identical_bytes_another_seed_differs(tmp_path):
    counts = {"train": 12, "similar": 3, "novel": 6}
    first = generate_object_set(tmp_path / "a", counts=counts, seed=3)
    generate_object_set(tmp_path / "b", counts=counts, seed=3)
    generate_object_set(tmp_path / "c", counts=counts, seed=4)
    files_a, files_b, files_c = (_files(tmp_path / name) for name in "abc")
    assert files_a == files_b
    assert files_a.keys() == files_c.keys()
    for spec in first.objects:
        visual = spec.paths.visual
        assert files_a[visual] != files_c[visual], spec.id


def test_rerun_skips_current_files_and_rewrites_stale_ones(tmp_path):
    counts = {"train": 3, "novel": 2}
    manifest = generate_object_set(tmp_path, counts=counts, seed=1)
    stamps = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*.obj")}
    stale = object_path(tmp_path, manifest.objects[0], "urdf")
    stale.write_text("<robot/>")
    again = generate_object_set(tmp_path, counts=counts, seed=1)
    assert again == manifest
    now = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*.obj")}
    changed = {p.parent for p in stamps if now[p] != stamps[p]}
    assert changed == {stale.parent}
    assert manifest.objects[0].digest in stale.read_text()


def test_splits_keep_novel_families_out_of_training(small_set, ycb_dir):
    _, manifest = small_set
    families = {
        split: {spec.family for spec in manifest.in_split(split)}
        for split in ("train", "similar", "novel")
    }
    assert families["train"] == set(TRAIN_FAMILIES) == families["similar"]
    assert families["novel"] == {*NOVEL_FAMILIES, "ycb"}
    assert not families["novel"] & (families["train"] | families["similar"])
    ycb = [spec for spec in manifest.objects if spec.source == "ycb"]
    assert {spec.id for spec in ycb} == {p.name for p in ycb_dir.iterdir() if p.is_dir()}
    assert all(spec.split == "novel" and Path(spec.paths.urdf).is_file() for spec in ycb)


def test_similar_instances_differ_from_train_instances(small_set):
    _, manifest = small_set
    train = [(s.family, json.dumps(s.params, sort_keys=True)) for s in manifest.in_split("train")]
    similar = [
        (s.family, json.dumps(s.params, sort_keys=True)) for s in manifest.in_split("similar")
    ]
    assert not set(train) & set(similar)
    assert len({s.seed for s in manifest.objects if s.seed is not None}) == sum(
        SMALL_COUNTS.values()
    )


def test_manifest_round_trips(small_set, tmp_path):
    root, manifest = small_set
    loaded = load_manifest(root / "manifest.json")
    assert loaded == manifest and loaded.schema_version == SCHEMA_VERSION
    write_manifest(loaded, tmp_path / "manifest.json")
    assert (tmp_path / "manifest.json").read_bytes() == (root / "manifest.json").read_bytes()


def test_manifest_with_another_schema_version_is_refused(small_set, tmp_path):
    root, _ = small_set
    raw = json.loads((root / "manifest.json").read_text())
    raw["schema_version"] = SCHEMA_VERSION + 1
    (tmp_path / "manifest.json").write_text(json.dumps(raw))
    with pytest.raises(InvalidInput, match="schema_version") as error:
        load_manifest(tmp_path / "manifest.json")
    assert error.value.field == "path"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"counts": {"train": -1}}, "counts"),
        ({"counts": {"train": 1.5}}, "counts"),
        ({"counts": {"validation": 3}}, "counts"),
        ({"seed": -2}, "seed"),
        ({"families": {"train": ["box", "teapot"]}}, "families"),
        ({"families": {"train": ["torus"]}}, "families"),
        ({"families": {"novel": ["mug"]}}, "families"),
        ({"families": {"similar": []}}, "families"),
        ({"ycb_dir": "/no/such/folder"}, "ycb_dir"),
    ],
)
def test_bad_arguments_name_the_argument(tmp_path, kwargs, field):
    with pytest.raises(InvalidInput, match=f"^{field}:") as error:
        generate_object_set(tmp_path, **kwargs)
    assert error.value.field == field
    assert not (tmp_path / "manifest.json").exists()


def test_unknown_family_and_missing_params_name_the_argument():
    with pytest.raises(InvalidInput, match="^family:"):
        sample_params("teapot", np.random.default_rng(0))
    with pytest.raises(InvalidInput, match="^family:"):
        build_shape("teapot", {})
    with pytest.raises(InvalidInput, match="^params:"):
        build_shape("box", {"x": 0.05})


def test_ycb_entries_read_mass_and_extents(ycb_dir):
    spec = ycb_spec(ycb_dir / "YcbMustardBottle")
    assert spec.mass == pytest.approx(0.603) and spec.family == "ycb"
    # the URDF turns the visual mesh 90 degrees about z: x and y extents swap
    raw = trimesh.load_mesh(ycb_dir / "YcbMustardBottle" / "visual.obj").extents
    np.testing.assert_allclose(spec.extents, [raw[1], raw[0], raw[2]], atol=1e-3)
    with pytest.raises(InvalidInput, match="^folder:"):
        ycb_spec(ycb_dir)


def test_cli_generates_and_lists(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    objects_cli.add_arguments(parser)
    argv = ["generate", "--out", str(tmp_path), "--train", "4", "--similar", "0", "--novel", "2"]
    assert objects_cli.run(parser.parse_args([*argv, "--no-ycb"])) == 0
    assert "6 objects (train 4, novel 2)" in capsys.readouterr().out
    assert objects_cli.run(parser.parse_args(["list", str(tmp_path)])) == 0
    listing = capsys.readouterr().out
    assert "train: 4\n  box: 1\n" in listing and "novel: 2\n  torus: 1\n" in listing


def test_cli_draws_the_family_picture(tmp_path):
    pytest.importorskip("matplotlib")
    out = objects_cli.render_family_picture(tmp_path / "families.png", seed=0)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------------- simulation


@pytest.fixture()
def bullet():
    pybullet = pytest.importorskip("pybullet")
    client = pybullet.connect(pybullet.DIRECT)
    yield pybullet, client
    pybullet.disconnect(client)


def _reset_with_plane(pb, client):
    pb.resetSimulation(physicsClientId=client)
    pb.setGravity(0, 0, -9.81, physicsClientId=client)
    plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=client)
    pb.createMultiBody(0, plane, physicsClientId=client)


@pytest.mark.sim
@pytest.mark.parametrize("family", list(FAMILIES))
def test_object_dropped_on_a_plane_rests_upright(bullet, tmp_path, family):
    pb, client = bullet
    split = "train" if FAMILIES[family].role == "train" else "novel"
    for index in range(3):
        generated = make_object(split, family, index, seed=0)
        for kind, text in generated.files.items():
            path = object_path(tmp_path, generated.spec, kind)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
        _reset_with_plane(pb, client)
        body = pb.loadURDF(
            str(object_path(tmp_path, generated.spec, "urdf")),
            basePosition=[0, 0, 0.01],
            flags=pb.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=client,
        )
        start = pb.getBasePositionAndOrientation(body, physicsClientId=client)[1]
        for _ in range(480):  # 2 s at the default 240 Hz
            pb.stepSimulation(physicsClientId=client)
        position, orientation = pb.getBasePositionAndOrientation(body, physicsClientId=client)
        velocity, spin = pb.getBaseVelocity(body, physicsClientId=client)
        turn = pb.getDifferenceQuaternion(start, orientation)
        angle = np.degrees(2 * np.arccos(min(1.0, abs(turn[3]))))
        assert angle < 3.0, (generated.spec.id, angle)
        assert np.linalg.norm(velocity) < 5e-3 and np.linalg.norm(spin) < 5e-2
        # resting on the plane: the centre of mass is back at its height in the object frame
        assert position[2] == pytest.approx(generated.spec.center_of_mass[2], abs=3e-3)


@pytest.mark.sim
def test_pybullet_keeps_the_mug_cavity(bullet, tmp_path):
    """PyBullet makes one convex hull per OBJ object: pieces keep the cavity, one fills it."""
    pb, client = bullet
    generated = make_object("train", "mug", 0, seed=0)
    folder = tmp_path / "mug"
    folder.mkdir()
    for kind, name in (
        ("urdf", "model.urdf"),
        ("visual", "visual.obj"),
        ("collision", "collision.obj"),
    ):
        (folder / name).write_text(generated.files[kind])
    pieces = generated.files["collision"]
    one_object = "o all\n" + "".join(
        line + "\n" for line in pieces.splitlines() if not line.startswith("o ")
    )
    (folder / "one.obj").write_text(one_object)
    (folder / "one.urdf").write_text(generated.files["urdf"].replace("collision.obj", "one.obj"))
    params = generated.spec.params
    axis_x = -0.5 * generated.spec.extents[0] + params["radius"]  # the handle is towards +x
    rest = {}
    for urdf in ("model.urdf", "one.urdf"):
        _reset_with_plane(pb, client)
        pb.loadURDF(str(folder / urdf), useFixedBase=True, physicsClientId=client)
        ball = pb.createCollisionShape(pb.GEOM_SPHERE, radius=0.01, physicsClientId=client)
        body = pb.createMultiBody(
            0.01, ball, basePosition=[axis_x, 0, params["height"] + 0.03], physicsClientId=client
        )
        for _ in range(480):
            pb.stepSimulation(physicsClientId=client)
        rest[urdf] = pb.getBasePositionAndOrientation(body, physicsClientId=client)[0][2]
    assert rest["model.urdf"] == pytest.approx(params["bottom"] + 0.01, abs=3e-3)
    assert rest["one.urdf"] == pytest.approx(params["height"] + 0.01, abs=3e-3)
