"""A physics oracle in MuJoCo: simulated stiffness acquisition and grasp trials (optional extra ``sim``)."""

from .scene import Scene, scene_xml
from .shell import CupShell, parse_object_spec, procedural_cups, shell_from_dict
from .surface import BottleShell, MeshShell

__all__ = ["BottleShell", "CupShell", "MeshShell", "Scene", "parse_object_spec", "procedural_cups", "scene_xml",
           "shell_from_dict"]
