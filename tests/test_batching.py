"""Batches of one compiled shape (`jaxwork.chunking`): padded chunks join back to the whole, and grasp batches
are checked (`gripper.as_grasp_batch`)."""

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

import jaxwork as jw
from jaxwork.chunking import map_in_chunks, pad_rows
from jaxwork.gripper import as_grasp_batch


def test_chunks_of_a_batch_join_back_to_the_whole():
    """Larger batches run as padded chunks of one compiled shape; leaves without the batch axis pass whole."""
    tree = {"x": jnp.arange(10.0), "y": jnp.arange(30.0).reshape(10, 3), "step": jnp.asarray(7)}
    shapes = []

    def fn(part):
        shapes.append(part["x"].shape)
        return {"x": 2 * part["x"], "y": part["y"] + 1, "step": part["step"] + 1}

    out = map_in_chunks(fn, tree, 10, 4)
    assert shapes == [(4,), (4,), (4,)]
    np.testing.assert_array_equal(out["x"], 2 * tree["x"])
    np.testing.assert_array_equal(out["y"], tree["y"] + 1)
    assert int(out["step"]) == 8

    shapes.clear()
    small = jax.tree.map(lambda x: x[:3] if x.ndim else x, tree)
    assert map_in_chunks(fn, small, 3, 4)["x"].shape == (3,) and shapes == [(3,)]  # one chunk runs as it is
    shapes.clear()
    np.testing.assert_array_equal(map_in_chunks(fn, small, 3, 4, pad_single=True)["x"], 2 * small["x"])
    assert shapes == [(4,)]


def test_padding_repeats_the_last_row():
    padded = pad_rows({"a": jnp.asarray([[1.0, 2.0], [3.0, 4.0]])}, 4)["a"]
    np.testing.assert_array_equal(padded, [[1, 2], [3, 4], [3, 4], [3, 4]])


@pytest.mark.parametrize("case", ["not_a_grasp", "unbatched", "empty", "nan"])
def test_bad_grasp_batches_raise_one_clear_error(case):
    one = jw.Grasp(jaxlie.SE3.identity(), jnp.asarray(0.05))
    batch = jw.Grasp(jaxlie.SE3.identity((3,)), jnp.full(3, 0.05))
    bad = {"not_a_grasp": np.zeros((3, 7)), "unbatched": one,
           "empty": jax.tree.map(lambda x: x[:0], batch),
           "nan": jw.Grasp(batch.T_object_gripper, batch.width.at[1].set(jnp.nan))}[case]
    with pytest.raises(jw.JaxworkError):
        as_grasp_batch(bad)


def test_grasp_batch_keeps_or_sets_the_dtype():
    batch = jw.Grasp(jaxlie.SE3(jnp.zeros((3, 7), jnp.float32).at[:, 0].set(1.0)), jnp.full(3, 0.05, jnp.float64))
    assert as_grasp_batch(batch).width.dtype == jnp.float32  # the poses' dtype
    assert as_grasp_batch(batch, jnp.float64).T_object_gripper.wxyz_xyz.dtype == jnp.float64
