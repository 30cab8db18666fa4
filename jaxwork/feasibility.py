"""Which refined poses are physical: both pads touch the object, none starts inside it, the opening fits the
stroke, the approach stays near where it started, and the host's collision checks (`sampling.check_grasps`)
pass at the opening the contacts ask for. `refinement` projects every proposed step onto these constraints
(step rejection rather than penalties: a violated constraint here has no useful gradient). ``setup`` and
``config`` are refinement's `refinement.RefineSetup` and `refinement.RefineConfig`."""

from __future__ import annotations

import functools
import itertools
import weakref

import jax
import jax.numpy as jnp
import numpy as np

from .contact import grasp_patches
from .gripper import Grasp
from .sampling import check_grasps

CLEARANCE = 0.005
"""m between each open pad and the object, as `sampling.sample_antipodal_grasps` leaves it."""

MIN_CLEARANCE = 0.001
"""m: the least room between each open pad and the object for a grasp to count as fitting the stroke (the
opening is then `CLEARANCE` per side or the whole stroke, whichever is less)."""

STEP_FRACTIONS = (1.0, 0.5, 0.25)
"""Fractions of the optimiser's update tried, longest first; the first that keeps the grasp physical wins."""


def physical(grasp: Grasp, approach0, setup, config):
    """Whether one grasp is physical (see the module docstring), and the object's extent between its pads'
    first touches (m), from which the opening follows.

    Pads are probed at a wider opening than the grasp's; at the opening it gets (extent plus its margin) an
    object off the grasp centre can leave one pad starting inside it. Checking that per step stopped most
    sampled grasps from moving at all (their widths are set on the grasp axis, not at the pads), so it is left
    to `sampling.check_grasps` (`project`), which tests the pads at the actual opening.
    """
    gripper = setup.model.gripper
    # Look with a wider opening than the current one, so that a step onto a wider part is seen as such.
    probe = Grasp(grasp.T_object_gripper, jnp.minimum(grasp.width + 2 * config.clearance, gripper.max_opening))
    patches = grasp_patches(setup.model.geometry, gripper, probe)
    extent = probe.width - jnp.sum(patches.travel)
    approach = grasp.axes[:, 2]
    ok = (jnp.all(patches.touches) & ~jnp.any(patches.too_wide) & (extent + 2 * MIN_CLEARANCE <= gripper.max_opening)
          & (approach @ approach0 >= config.min_approach_cos))
    return ok, extent


HOST_MESHES: weakref.WeakValueDictionary = weakref.WeakValueDictionary()  # index → mesh, for `host_check`
_counter = itertools.count()


def mesh_index(mesh) -> int:
    """A small integer naming ``mesh`` for the host checks. The compiled step takes it as data, not as a static
    argument, so that every object (e.g. the same mesh loaded twice) shares one compiled program."""
    for index, known in HOST_MESHES.items():
        if known is mesh:
            return index
    index = next(_counter)
    HOST_MESHES[index] = mesh
    return index


def host_check(index, poses, widths, *, gripper):
    """`sampling.check_grasps` as a host callback: mesh ``index`` (any shape, one value), poses ``(*, 4, 4)``,
    widths ``(*,)`` → passed ``(*,)``."""
    mesh = HOST_MESHES[int(np.asarray(index).reshape(-1)[0])]
    widths = np.asarray(widths, np.float64)
    flat = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    return check_grasps(mesh, gripper, flat, widths.reshape(-1)).passed.reshape(widths.shape)


def project(grasp: Grasp, update, approach0, margin, setup, config):
    """The longest fraction of ``update`` (scaled twist ``(6,)``) that keeps ``grasp`` physical, with the
    opening its contacts ask for (extent plus the grasp's own ``margin``), and that fraction (0: none)."""
    fractions = jnp.asarray(STEP_FRACTIONS, update.dtype)  # longest first
    # The fractions as one batch: a single copy of the contact code in the compiled step, not one per fraction.
    moved = jax.vmap(lambda f: grasp.perturbed(f * update * setup.twist_unit))(fractions)
    ok, extent = jax.vmap(lambda g: physical(g, approach0, setup, config))(moved)
    widths = jnp.minimum(extent + margin, setup.model.gripper.max_opening).astype(grasp.width.dtype)  # (F,)
    ok &= jax.pure_callback(functools.partial(host_check, gripper=setup.model.gripper),
                            jax.ShapeDtypeStruct(ok.shape, jnp.bool_), setup.mesh_index,
                            moved.T_object_gripper.as_matrix(), widths, vmap_method="expand_dims")
    first = jnp.argmax(ok)  # the longest that is physical (index 0 if none is, masked below)
    candidate = Grasp(jax.tree.map(lambda x: x[first], moved.T_object_gripper), widths[first])
    any_ok = jnp.any(ok)
    best_grasp = jax.tree.map(lambda a, b: jnp.where(any_ok, a, b), candidate, grasp)
    return best_grasp, jnp.where(any_ok, fractions[first], 0.0)



@functools.partial(jax.jit, static_argnames=("config",))
def physical_batch(grasps: Grasp, approach0, setup, *, config):
    """`physical` of a batch of grasps ``(n,)`` with their starting approach axes ``(n, 3)``, compiled."""
    return jax.vmap(lambda g, a: physical(g, a, setup, config))(grasps, approach0)


