"""jaxwork: minimal-work grasp quality for deformable hollow objects (Xu et al., ICRA 2020), in JAX.

The public API is imported lazily (PEP 562): ``import jaxwork`` loads neither JAX nor any stage module, and
``jaxwork.score`` (or ``from jaxwork import score``) imports `jaxwork.scoring` on first use. So the parts that
need no JAX (`jaxwork.evaluate` recomputing its tables from stored scores, `jaxwork.io`) run without it.
"""

from __future__ import annotations

import importlib

from .errors import JaxworkError as JaxworkError
from .version import __version__ as __version__

_MODULES = ("arguments", "batch", "chunking", "contact", "friction", "grasp_formats", "gripper", "io",
            "limit_surface", "metrics", "objects", "pipeline", "reference", "refinement", "runtime", "sampling",
            "scoring", "searching", "solver", "stiffness", "tasks", "view", "viz")
"""The submodules `jaxwork.NAME` names without an import of its own."""

_ALIASES = {"batching": "chunking"}  # the old name of `chunking`, for old code

_EXPORTS = {
    "contact": ("ContactPatch", "MeshGeometry", "bake_mesh", "baked_geometry", "contact_patch", "grasp_patches"),
    "friction": ("ScrewTwists", "batch_friction_wrenches", "friction_wrenches", "patch_length", "sample_screw_twists"),
    "gripper": ("PRESETS", "Grasp", "ParallelJawGripper", "gripper_preset", "load_gripper", "sample_perturbations"),
    "limit_surface": ("LimitSurface", "batch_limit_surfaces", "ellipsoid_directions", "fit_limit_surface",
                      "grasp_limit_surfaces", "linearize", "patch_limit_surface"),
    "metrics": ("Normalization", "Qualities", "QualitySpec", "grasp_qualities", "squeeze_fraction", "work"),
    "objects": ("ObjectModel", "bottle", "box", "cup", "load_object", "paper_object"),
    "pipeline": ("sample_grasp_problems",),
    "refinement": ("RefinementProblem", "RefineResult", "refine", "refinement_objective", "refinement_problem"),
    "sampling": ("perturbed_poses", "sample_antipodal_grasps", "sample_grasps"),
    "scoring": ("Scores", "score", "score_tasks"),
    "searching": ("SearchResult", "search"),
    "solver": ("GraspProblem", "SolverOptions", "SolverResult", "grasp_problem", "solve_min_force", "solve_min_work"),
    "stiffness": ("StiffnessMap", "read_measurements_csv", "read_stiffness_json", "stiffness_from_measurement",
                  "write_stiffness_json"),
    "tasks": ("Task",),
}
"""Each module -> the names ``jaxwork`` re-exports from it."""

_HOME = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted({"JaxworkError", *_MODULES, *_ALIASES, *_HOME})


def __getattr__(name: str):
    if name in _MODULES or name in _ALIASES:
        value = importlib.import_module(f".{_ALIASES.get(name, name)}", __name__)
    elif name in _HOME:
        value = getattr(importlib.import_module(f".{_HOME[name]}", __name__), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value  # once imported, an ordinary attribute
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
