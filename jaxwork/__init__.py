"""jaxwork: minimal-work grasp quality for deformable hollow objects (Xu et al., ICRA 2020), in JAX."""

from . import (
    arguments,
    batch,
    chunking,
    contact,
    friction,
    grasp_formats,
    gripper,
    io,
    limit_surface,
    metrics,
    objects,
    pipeline,
    reference,
    refinement,
    runtime,
    sampling,
    scoring,
    searching,
    solver,
    stiffness,
    tasks,
    view,
    viz,
)
from . import chunking as batching  # the old name of `chunking`, for old code
from .contact import ContactPatch, MeshGeometry, bake_mesh, baked_geometry, contact_patch, grasp_patches
from .errors import JaxworkError
from .friction import ScrewTwists, batch_friction_wrenches, friction_wrenches, patch_length, sample_screw_twists
from .gripper import PRESETS, Grasp, ParallelJawGripper, gripper_preset, load_gripper, sample_perturbations
from .limit_surface import (
    LimitSurface,
    batch_limit_surfaces,
    ellipsoid_directions,
    fit_limit_surface,
    grasp_limit_surfaces,
    linearize,
    patch_limit_surface,
)
from .metrics import Normalization, Qualities, QualitySpec, grasp_qualities, squeeze_fraction, work
from .objects import ObjectModel, bottle, box, cup, load_object, paper_object
from .pipeline import sample_grasp_problems
from .refinement import RefinementProblem, RefineResult, refine, refinement_objective, refinement_problem
from .sampling import perturbed_poses, sample_antipodal_grasps, sample_grasps
from .scoring import Scores, score, score_tasks
from .searching import SearchResult, search
from .solver import GraspProblem, SolverOptions, SolverResult, grasp_problem, solve_min_force, solve_min_work
from .stiffness import (
    StiffnessMap,
    read_measurements_csv,
    read_stiffness_json,
    stiffness_from_measurement,
    write_stiffness_json,
)
from .tasks import Task
from .version import __version__ as __version__

__all__ = [  # sorted
    "ContactPatch", "Grasp", "GraspProblem", "JaxworkError", "LimitSurface", "MeshGeometry", "Normalization",
    "ObjectModel", "PRESETS", "ParallelJawGripper", "Qualities", "QualitySpec", "RefineResult", "RefinementProblem",
    "Scores", "ScrewTwists", "SearchResult", "SolverOptions", "SolverResult", "StiffnessMap", "Task", "arguments",
    "bake_mesh", "baked_geometry", "batch", "batch_friction_wrenches", "batch_limit_surfaces", "batching", "bottle",
    "box", "chunking", "contact", "contact_patch", "cup", "ellipsoid_directions", "fit_limit_surface", "friction",
    "friction_wrenches", "grasp_formats", "grasp_limit_surfaces", "grasp_patches", "grasp_problem", "grasp_qualities",
    "gripper", "gripper_preset", "io", "limit_surface", "linearize", "load_gripper", "load_object", "metrics",
    "objects", "paper_object", "patch_length", "patch_limit_surface", "perturbed_poses", "pipeline",
    "read_measurements_csv", "read_stiffness_json", "reference", "refine", "refinement", "refinement_objective",
    "refinement_problem", "runtime", "sample_antipodal_grasps", "sample_grasp_problems", "sample_grasps",
    "sample_perturbations", "sample_screw_twists", "sampling", "score", "score_tasks", "scoring", "search",
    "searching", "solve_min_force", "solve_min_work", "solver", "squeeze_fraction", "stiffness",
    "stiffness_from_measurement", "tasks", "view", "viz", "work", "write_stiffness_json",
]
