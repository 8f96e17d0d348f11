"""Sanity suite of the simulated grasp trial (PyBullet)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet")

from service.errors import InvalidInput  # noqa: E402
from service.geometry.grasps import GraspBatch  # noqa: E402
from service.hand.joints import HALF_CLOSED_PRESHAPE, OPEN_PRESHAPE  # noqa: E402
from service.sim.trial import (  # noqa: E402
    TrialResult,
    TrialSettings,
    TrialWorld,
    rest_pose,
    run_trials,
)

pytestmark = pytest.mark.sim

CUBE_SIZE = 0.06
# Palm facing down onto the cube: palm_link z up (its inner palm normal, -z, points down)
# and the approach axis +x horizontal. The cube centre sits at (0.06, -0.005, -0.06) in
# palm_link, under the proximal phalanges: closing hooks the fingertips around the far side
# and presses the cube against the thumb base.
CUBE_IN_PALM = np.array([0.06, -0.005, -0.06])


def write_cube(path: Path, *, size: float = CUBE_SIZE, mass: float = 0.1) -> Path:
    """A URDF box centred on its frame, with the trial's friction."""
    inertia = mass * size * size / 6.0
    path.write_text(
        f"""<?xml version="1.0"?>
<robot name="cube"><link name="base">
<contact><lateral_friction value="0.8"/></contact>
<inertial><origin xyz="0 0 0"/><mass value="{mass}"/>
<inertia ixx="{inertia}" ixy="0" ixz="0" iyy="{inertia}" iyz="0" izz="{inertia}"/></inertial>
<collision><geometry><box size="{size} {size} {size}"/></geometry></collision>
</link></robot>
""",
        encoding="utf-8",
    )
    return path


@pytest.fixture(scope="module")
def cube(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_cube(tmp_path_factory.mktemp("cube") / "cube.urdf")


def grasps(positions: list[np.ndarray], preshape: np.ndarray = OPEN_PRESHAPE) -> GraspBatch:
    """Palm-facing-down grasps (palm_link axes = object axes) at the given palm origins."""
    count = len(positions)
    return GraspBatch(
        np.tile(np.eye(3), (count, 1, 1)),
        np.array(positions, dtype=np.float64),
        np.tile(preshape, (count, 1)),
        "object",
    )


TOP_GRASP = -CUBE_IN_PALM  # palm origin in the cube frame (rotation = identity)


def test_power_grasp_of_cube_from_above_succeeds(cube: Path) -> None:
    (result,) = run_trials(cube, grasps([TOP_GRASP]))
    assert result.label == "success", result
    assert result.failure_reason is None
    assert result.lift_height_m >= 0.15
    assert any(link.endswith("_distal_link") for link in result.contact_links)
    assert result.sim_time_s > 0.0 and result.wall_time_s > 0.0


def test_free_space_object_floats_until_grasped(cube: Path) -> None:
    # No table: gravity is off while the fingers close, so an untouched cube stays put.
    away = TOP_GRASP + np.array([0.0, 0.0, 0.10])
    (result,) = run_trials(cube, grasps([away]), TrialSettings(table=False))
    assert result.failure_reason == "no_contact_after_close"
    assert abs(result.lift_height_m) < 1e-6


def test_open_hand_ten_centimetres_away_fails(cube: Path) -> None:
    away = TOP_GRASP + np.array([0.0, 0.0, 0.10])
    (result,) = run_trials(cube, grasps([away]))
    assert result.label == "failure"
    assert result.failure_reason == "no_contact_after_close"
    assert result.contact_links == []
    assert abs(result.lift_height_m) < 1e-3


def test_palm_inside_the_object_is_a_collision(cube: Path) -> None:
    (result,) = run_trials(cube, grasps([np.zeros(3)]))
    assert result.label == "collision"
    assert result.failure_reason == "initial_penetration"
    assert result.sim_time_s == 0.0


def test_hand_in_the_table_is_a_collision(cube: Path) -> None:
    below = TOP_GRASP - np.array([0.0, 0.0, 0.05])  # palm body through the table plane
    (result,) = run_trials(cube, grasps([below]))
    assert result.label == "collision"


def test_same_trial_twice_gives_the_same_result(cube: Path) -> None:
    other = TOP_GRASP + np.array([0.01, 0.0, 0.0])
    batch = grasps([TOP_GRASP, other, TOP_GRASP])
    first, _, again = run_trials(cube, batch)
    (alone,) = run_trials(cube, grasps([TOP_GRASP]))
    for result in (again, alone):
        assert result.label == first.label
        assert abs(result.lift_height_m - first.lift_height_m) <= 1e-9
        assert result.contact_links == first.contact_links


def test_trial_world_reuses_one_world(cube: Path) -> None:
    with TrialWorld(cube, TrialSettings(), object_pose=np.eye(4)) as world:
        first = world.run(grasps([TOP_GRASP]))
        second = world.run(grasps([TOP_GRASP]))
    assert [r.label for r in first] == [r.label for r in second] == ["success"]
    assert first[0].lift_height_m == pytest.approx(second[0].lift_height_m, abs=1e-9)


def test_object_rests_on_the_table(cube: Path) -> None:
    lifted = np.eye(4)
    lifted[:3, 3] = [0.1, -0.2, 0.5]  # height is replaced: the cube is put on the table
    pose = rest_pose(cube, TrialSettings(), object_pose=lifted)
    assert pose[2, 3] == pytest.approx(CUBE_SIZE / 2, abs=2e-3)
    assert pose[:2, 3] == pytest.approx([0.1, -0.2], abs=2e-3)


def test_grasps_follow_the_object_pose(cube: Path) -> None:
    turned = np.eye(4)
    turned[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # 90 deg about z
    turned[:3, 3] = [0.3, 0.1, 0.0]
    (result,) = run_trials(cube, grasps([TOP_GRASP]), object_pose=turned)
    assert result.label == "success"


def test_half_closed_preshape_grasps_the_cube(cube: Path) -> None:
    (result,) = run_trials(cube, grasps([TOP_GRASP], HALF_CLOSED_PRESHAPE))
    assert result.label == "success", result


def test_bare_mesh_object(tmp_path: Path) -> None:
    trimesh = pytest.importorskip("trimesh")
    mesh_path = tmp_path / "cube.obj"
    trimesh.creation.box(extents=[CUBE_SIZE] * 3).export(mesh_path)
    (result,) = run_trials(mesh_path, grasps([TOP_GRASP]))
    assert result.label == "success", result


def test_ycb_foam_brick_top_grasp_succeeds(ycb_dir: Path) -> None:
    # Palm facing down, 2 cm above the brick's top face (z = 0.036 in the brick frame), the
    # brick under the proximal phalanges. Found by a grid search: the region of success is
    # about 2 cm wide along x and 5 mm in height (collisions or slips outside it).
    palm = np.array([-0.090, 0.018, 0.058])
    (result,) = run_trials(ycb_dir / "YcbFoamBrick", grasps([palm]))
    assert result.label == "success", result


def test_bad_arguments_are_named(cube: Path, tmp_path: Path) -> None:
    with pytest.raises(InvalidInput) as error:
        run_trials(tmp_path / "missing", grasps([TOP_GRASP]))
    assert error.value.field == "object_path"
    with pytest.raises(InvalidInput) as error:
        run_trials(cube, grasps([TOP_GRASP]), object_pose=np.full((4, 4), np.nan))
    assert error.value.field == "object_pose"
    with pytest.raises(InvalidInput) as error:
        run_trials(cube, "not a batch")  # type: ignore[arg-type]
    assert error.value.field == "grasps"


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="success_height_m"):
        TrialSettings(success_height_m=0.3, lift_height_m=0.2)
    with pytest.raises(ValueError):
        TrialSettings(time_step=0.0)


def test_result_is_a_typed_message() -> None:
    result = TrialResult(label="failure", lift_height_m=0.0, failure_reason="lost_contact")
    assert TrialResult.model_validate_json(result.model_dump_json()) == result
    with pytest.raises(ValueError):
        TrialResult(label="maybe", lift_height_m=0.0)  # type: ignore[arg-type]


def test_torsional_friction_is_set_on_hand_and_object(cube: Path) -> None:
    from service.sim.pybullet_world import pybullet

    bullet = pybullet()
    settings = TrialSettings()
    assert settings.friction == 0.8  # lateral friction is the documented one
    with TrialWorld(cube, settings, object_pose=np.eye(4)) as trial_world:
        world = trial_world.world
        assert world.hand is not None and world.object is not None
        for body, link in ((world.hand, -1), (world.hand, 3), (world.object, -1)):
            info = bullet.getDynamicsInfo(body, link, physicsClientId=world.client)
            assert info[1] == pytest.approx(0.8)  # lateral
            assert info[7] == pytest.approx(settings.spinning_friction_m)  # spinning


def test_squeeze_phase_before_the_lift(cube: Path) -> None:
    (quick,) = run_trials(cube, grasps([TOP_GRASP]), TrialSettings(squeeze_time_s=0.0))
    (squeezed,) = run_trials(cube, grasps([TOP_GRASP]))
    assert quick.label == squeezed.label == "success"
    assert squeezed.sim_time_s == pytest.approx(
        quick.sim_time_s + TrialSettings().squeeze_time_s, abs=0.02
    )


# A grasp of the served lvm on the YCB hammer (a two-piece collision shape), benchmark
# scene YcbHammer / trial 0 (object frame; rounded). With saveState / restoreState between
# grasps it lifted the hammer 0.1395 m when run first and 0.1167 m when run again.
HAMMER_YAW = 1.881416023467836
HAMMER_PALM = [
    [0.959842, -0.263819, 0.095412, -0.061324],
    [0.280542, 0.902251, -0.327476, -0.030008],
    [0.000309, 0.341092, 0.94003, 0.051143],
    [0.0, 0.0, 0.0, 1.0],
]
HAMMER_JOINTS = [
    0.261797, 0.48669, 0.297185, -0.0, 0.448922, 0.321223, -0.0, 0.460728, 0.289351,
    0.0, 0.460017, 0.306908, 0.0, 0.475702, 0.31821,
]  # fmt: skip


def test_a_grasp_gives_the_same_result_whatever_ran_before(ycb_dir: Path) -> None:
    from service.evaluation.scene import yaw_pose

    palm = np.array(HAMMER_PALM)
    u, _, vt = np.linalg.svd(palm[:3, :3])
    palm[:3, :3] = u @ vt  # re-orthonormalise the rounded rotation
    grasp = GraspBatch.from_matrices(palm[None], [HAMMER_JOINTS], frame_id="object")
    urdf = ycb_dir / "YcbHammer" / "model.urdf"
    with TrialWorld(urdf, TrialSettings(), object_pose=yaw_pose(HAMMER_YAW)) as world:
        first = world.run(grasp)[0]
        settled = world.object_pose.copy()
        second, third = world.run(grasp[[0, 0]])
        np.testing.assert_array_equal(world.object_pose, settled)
    outcomes = [r.model_dump(exclude={"wall_time_s"}) for r in (first, second, third)]
    assert outcomes[0] == outcomes[1] == outcomes[2]
    assert first.lift_height_m > 0.05  # the hand does lift it (a test that can fail)
