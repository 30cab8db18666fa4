"""A physics oracle in MuJoCo: simulated stiffness acquisition and grasp trials (optional extra ``sim``)."""

from .scene import Scene, scene_xml
from .shell import CupShell, parse_object_spec, procedural_cups

__all__ = ["CupShell", "Scene", "parse_object_spec", "procedural_cups", "scene_xml"]
