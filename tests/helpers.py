"""What several test files share: the paper-data folder, error-message and pytree helpers, and the analytic
two-disk lift (tests/test_solver.py, tests/test_solver_work.py). Fixtures live in tests/conftest.py.

Imported as ``from helpers import ...`` (pytest puts tests/ on ``sys.path``)."""

import json
import os
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

# ---------------------------------------------------------------------------------------------- shared data

# The paper's objects: $JAXWORK_DATA (as `jaxwork.objects.paper_object` reads it) or ../shared/data/paper-objects
# beside the repository. Absent in a fresh clone: tests that need it skip with this reason.
PAPER_DATA = Path(os.environ.get("JAXWORK_DATA")
                  or Path(__file__).resolve().parents[2] / "shared" / "data" / "paper-objects")
NO_PAPER_DATA = f"paper-objects data folder {PAPER_DATA} is absent (shared test data; set JAXWORK_DATA)"
needs_paper_data = pytest.mark.skipif(not PAPER_DATA.is_dir(), reason=NO_PAPER_DATA)


def object_named(name):
    """The built-in cup for ``"cup"``, else the paper's object ``name`` from `PAPER_DATA` (skips without it)."""
    from jaxwork.objects import cup, paper_object

    if name == "cup":
        return cup()
    if not PAPER_DATA.is_dir():
        pytest.skip(NO_PAPER_DATA)
    return paper_object(name, data_dir=PAPER_DATA)


# ---------------------------------------------------------------------------------------------- errors


def assert_one_sentence(error: pytest.ExceptionInfo, *words: str) -> None:
    """The raised message is one sentence (no line break, one final full stop) naming every one of ``words``."""
    msg = str(error.value)
    assert "\n" not in msg and msg.endswith("."), msg
    assert re.search(r"[.!?]\s+[A-Z]", msg) is None, f"more than one sentence: {msg}"
    for w in words:
        assert w.lower() in msg.lower(), f"{w!r} not in {msg!r}"


# ---------------------------------------------------------------------------------------------- pytrees


def take(tree, i):
    """Row(s) ``i`` of every leaf."""
    return jax.tree.map(lambda x: x[i], tree)


def stack(trees):
    """A batch of pytrees of the same structure, along a new leading axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def concat(trees):
    """Batches of pytrees joined along their leading axis."""
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *trees)


def host(tree):
    """Every leaf as a numpy array."""
    return jax.tree.map(np.asarray, tree)


def all_finite(tree) -> bool:
    """Whether every floating leaf is finite (integer and boolean leaves are ignored)."""
    return all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree.leaves(tree)
               if jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact))


def nonfinite(tree):
    """The fields (a dataclass) or positions (a sequence) of ``tree`` that hold a non-finite value."""
    if hasattr(tree, "__dict__"):
        return [k for k, v in vars(tree).items() if not all_finite(v)]
    return [i for i, v in enumerate(tree) if not all_finite(v)]


def assert_result_dtypes(res, dtype):
    """Every float field of a `SolverResult` has ``dtype``; the verdict is bool, the counts integers."""
    for name, value in vars(res).items():
        if name == "resisted":
            assert value.dtype == np.bool_, name
        elif name in ("iterations", "result"):
            assert np.issubdtype(value.dtype, np.integer), name
        else:
            assert value.dtype == dtype, name


# ---------------------------------------------------------------------------------------------- two-disk lift

# Two flat disk pads at ±y squeezing a box against gravity −z: the analytic case the solver tests share.
MASS, G, MU, RADIUS, WIDTH, F_MAX = 0.3, 9.81, 0.5, 0.01, 0.06, 235.0
WEIGHT = MASS * G
LENGTH = RADIUS / np.sqrt(2.0)
STIFF = 1e12
F64 = jnp.float64


def disk_A_scaled(mu=MU, radius=RADIUS, length=LENGTH):
    """Exact ellipsoid of a uniform disk with normal ``y``, scaled coordinates ``(force, torque / L)``."""
    torsion = 1.0 / ((2.0 / 3.0) * mu * radius / length) ** 2
    return np.diag([1.0 / mu**2, STIFF, 1.0 / mu**2, STIFF, torsion, STIFF])


def disk_problem(offset=0.0, A=None, length_scale=(LENGTH, LENGTH), valid=(True, True), max_force=F_MAX,
                 disturbance=(0.0, 0.0, -WEIGHT, 0.0, 0.0, 0.0), center_of_mass=None):
    """Pads at ``±y`` (centres ``(0, ±w/2, 0)``), the box's centre of mass at ``(offset, 0, 0)`` unless given:
    a float64 `solver.GraspProblem`."""
    from jaxwork.solver import GraspProblem

    center_of_mass = (offset, 0.0, 0.0) if center_of_mass is None else center_of_mass
    A = np.stack([disk_A_scaled()] * 2) if A is None else np.asarray(A)
    return GraspProblem(
        A_scaled=jnp.asarray(A, F64), length_scale=jnp.asarray(length_scale, F64),
        centers=jnp.asarray([[0.0, WIDTH / 2, 0.0], [0.0, -WIDTH / 2, 0.0]], F64),
        normal_wrenches=jnp.asarray([[0.0, -1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0, 0.0, 0.0]], F64),
        valid=jnp.asarray(valid), center_of_mass=jnp.asarray(center_of_mass, F64),
        disturbance=jnp.asarray(disturbance, F64), max_force=jnp.asarray(max_force, F64))


def solve_one(problem, options):
    """`solver.solve_min_force` of one problem, jitted once for the suite (options static): the solver tests
    share its compiled programs."""
    return _solve_one(problem, options)


def _solve_one_impl(problem, options):
    from jaxwork.solver import solve_min_force

    return solve_min_force(problem, options)


_solve_one = jax.jit(_solve_one_impl, static_argnums=1)


def lift_total(offset):
    """Analytic minimal total force: each pad lifts ``mg/2`` and twists ``mgd/2`` about its normal."""
    return 2 * np.hypot(WEIGHT / (2 * MU), 3 * WEIGHT * offset / (4 * MU * RADIUS))


# ---------------------------------------------------------------------------------------------- trial datasets
# (tests/test_evaluate.py, tests/test_evaluate_protocol.py)


def write_dataset(folder, cup, rows, objects=(("cup", 0.1, 0.5),), extra_lines=()):
    """A dataset folder with the cup's mesh and stiffness under each (name, mass, friction) of ``objects``."""
    from jaxwork.stiffness import write_stiffness_json

    (folder / "objects").mkdir(parents=True)
    cup.mesh.export(folder / "objects" / "cup.obj")
    write_stiffness_json(cup.stiffness, folder / "objects" / "cup.stiffness.json")
    for name, mass, friction in objects:
        spec = {"mesh": "cup.obj", "stiffness": "cup.stiffness.json", "mass": mass,
                "center_of_mass": cup.center_of_mass.tolist(), "friction": friction}
        (folder / "objects" / f"{name}.json").write_text(json.dumps(spec))
    lines = [json.dumps(row) for row in rows] + list(extra_lines)
    (folder / "trials.jsonl").write_text("\n".join(lines) + "\n")
    return folder


def trial(i, params, width, obj="cup", task="lift", success=True, **extra):
    """One row of ``trials.jsonl`` (id ``t{i}``, 40 N unless ``extra`` says otherwise)."""
    return {"id": f"t{i}", "object": obj, "task": task, "T_object_gripper": list(map(float, params)),
            "width": float(width), "squeeze_force": 40.0, "success": bool(success), **extra}
