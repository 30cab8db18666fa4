"""jaxwork: minimal-work grasp quality for deformable hollow objects (Xu et al., ICRA 2020), in JAX."""

from . import (
               contact,
               friction,
               gripper,
               limit_surface,
               metrics,
               objects,
               reference,
               sampling,
               scoring,
               solver,
               stiffness,
               tasks,
)
from . import refine as refinement  # the module jaxwork/refine.py; `jaxwork.refine` is its function
from .contact import ContactPatch, MeshGeometry, bake_mesh, baked_geometry, contact_patch, grasp_patches
from .errors import JaxworkError
from .friction import ScrewTwists, friction_wrenches, patch_length, sample_screw_twists
from .gripper import Grasp, ParallelJawGripper, sample_perturbations
from .limit_surface import (
               LimitSurface,
               ellipsoid_directions,
               fit_limit_surface,
               grasp_limit_surfaces,
               linearize,
               patch_limit_surface,
)
from .metrics import Normalization, Qualities, grasp_qualities, work
from .objects import ObjectModel, bottle, box, cup, load_object, paper_object
from .refine import RefineResult, refine, refinement_objective
from .sampling import perturbed_poses, sample_antipodal_grasps, sample_grasp_problems, sample_grasps
from .scoring import Scores, score, score_tasks
from .solver import GraspProblem, SolverOptions, SolverResult, grasp_problem, solve_min_force, solve_min_work
from .stiffness import StiffnessMap, stiffness_from_measurement
from .tasks import Task

__version__ = "0.1.0"

__all__ = [
    "ContactPatch", "Grasp", "GraspProblem", "JaxworkError", "LimitSurface", "MeshGeometry", "Normalization",
    "ObjectModel", "ParallelJawGripper", "Qualities", "Scores", "ScrewTwists", "SolverOptions", "SolverResult",
    "StiffnessMap", "Task", "bake_mesh", "bottle", "grasp_qualities", "metrics", "score", "score_tasks", "scoring",
    "tasks", "work",
    "box", "contact", "contact_patch", "cup", "ellipsoid_directions", "fit_limit_surface", "friction",
    "friction_wrenches", "grasp_limit_surfaces", "grasp_patches", "grasp_problem", "gripper", "limit_surface",
    "linearize", "load_object", "objects", "paper_object", "patch_length", "patch_limit_surface",
    "perturbed_poses", "reference", "refinement", "refine", "RefineResult", "refinement_objective",
    "sample_antipodal_grasps", "sample_grasp_problems", "sample_perturbations",
    "sample_grasps", "sample_screw_twists", "sampling", "solve_min_force", "solve_min_work", "solver", "stiffness",
    "stiffness_from_measurement",
]
