import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from service.errors import InvalidInput
from service.geometry.grasps import GraspBatch
from service.geometry.rotations import make_transforms
from service.hand.joints import JOINT_NAMES_15, OPEN_PRESHAPE


def make_batch(n: int = 5, seed: int = 0) -> GraspBatch:
    rng = np.random.default_rng(seed)
    rotations = Rotation.random(n, random_state=seed).as_matrix()
    return GraspBatch(
        rotations,
        rng.uniform(-0.2, 0.2, (n, 3)),
        np.tile(OPEN_PRESHAPE, (n, 1)),
        frame_id="object_centroid",
    )


def test_matrices_and_quaternions_round_trip():
    batch = make_batch()
    again = GraspBatch.from_matrices(batch.as_matrices(), batch.joints, frame_id="object_centroid")
    np.testing.assert_allclose(again.rotations, batch.rotations, atol=1e-12)
    for order in ("xyzw", "wxyz"):
        q = batch.quaternions(order=order)
        back = GraspBatch.from_positions_quaternions(
            batch.translations, q, batch.joints, order=order, frame_id="object_centroid"
        )
        np.testing.assert_allclose(back.rotations, batch.rotations, atol=1e-12)


def test_transformed_changes_frame_and_composes():
    batch = make_batch()
    t_world_centroid = make_transforms(
        Rotation.from_euler("z", 30, degrees=True).as_matrix()[None], np.array([[0.5, 0.1, 0.2]])
    )[0]
    world = batch.transformed(t_world_centroid, frame_id="world")
    assert world.frame_id == "world"
    expected = t_world_centroid @ batch.as_matrices()
    np.testing.assert_allclose(world.as_matrices(), expected, atol=1e-12)
    back = world.transformed(np.linalg.inv(t_world_centroid), frame_id="object_centroid")
    np.testing.assert_allclose(back.translations, batch.translations, atol=1e-12)


def test_joints_are_reordered_by_name():
    batch = make_batch()
    reversed_names = tuple(reversed(JOINT_NAMES_15))
    reordered = batch.joints_in_order(reversed_names)
    np.testing.assert_array_equal(reordered, batch.joints[:, ::-1])
    other = GraspBatch(batch.rotations, batch.translations, reordered, "x", reversed_names)
    np.testing.assert_array_equal(other.joints_in_order(JOINT_NAMES_15), batch.joints)


def test_indexing_keeps_batch_dimension():
    batch = make_batch()
    assert len(batch[0]) == 1
    assert len(batch[1:4]) == 3
    assert len(batch[np.array([0, 2])]) == 2


@pytest.mark.parametrize(
    ("field", "mutate", "message"),
    [
        ("translations", lambda kw: kw.update(translations=np.full((5, 3), np.nan)), "NaN"),
        ("joints", lambda kw: kw.update(joints=np.zeros((5, 14))), "joints"),
        ("rotations", lambda kw: kw.update(rotations=np.zeros((5, 3, 3))), "rotations"),
        ("frame_id", lambda kw: kw.update(frame_id=""), "frame_id"),
        ("joint_names", lambda kw: kw.update(joint_names=("a",) * 15), "joint_names"),
    ],
)
def test_bad_input_names_the_field(field, mutate, message):
    batch = make_batch()
    kwargs = dict(
        rotations=batch.rotations,
        translations=batch.translations,
        joints=batch.joints,
        frame_id="camera",
    )
    mutate(kwargs)
    with pytest.raises(InvalidInput, match=message) as info:
        GraspBatch(**kwargs)
    assert info.value.field == field
