"""PlugWatch's compression screw feeder model (thesis chapters 5-7, MODEL_NOTES.md).

Pure computation: no I/O, no logging. SI units inside; every field carries its unit.

>>> from model import evaluate, demo_scene
>>> result = evaluate(demo_scene())
>>> result.peak_pressure_pa > demo_scene().backpressure_pa
True
"""

from model.assembly import SCREW_STARTS, ScrewStart
from model.batch import BatchResult, evaluate_batch
from model.chain import METHODS, Scene, compile_geometry, evaluate
from model.demo import DEMO_VARIANTS, demo_feedstock, demo_geometry, demo_scene
from model.errors import (
    ModelError,
    ModelInputError,
    ModelIntegrationError,
    ModelRangeError,
    ModelWarning,
    WarningCode,
)
from model.feedstock import Feedstock, internal_friction_from_dem_deg, psi_w, taper_coefficients
from model.geometry import Geometry, Node, channel_width_m, helix_angle_rad
from model.plug import OdeOptions
from model.results import ModelResult, PerUnitBackpressure, PlugPiece, Profile, TorqueBreakdown
from model.scene_io import scene_from_dict
from model.sweep import SweepRow, sweep_scene, thesis_sweep

__all__ = [
    "DEMO_VARIANTS",
    "METHODS",
    "SCREW_STARTS",
    "BatchResult",
    "Feedstock",
    "Geometry",
    "ModelError",
    "ModelInputError",
    "ModelIntegrationError",
    "ModelRangeError",
    "ModelResult",
    "ModelWarning",
    "Node",
    "OdeOptions",
    "PerUnitBackpressure",
    "PlugPiece",
    "Profile",
    "Scene",
    "ScrewStart",
    "SweepRow",
    "TorqueBreakdown",
    "WarningCode",
    "channel_width_m",
    "compile_geometry",
    "demo_feedstock",
    "demo_geometry",
    "demo_scene",
    "evaluate",
    "evaluate_batch",
    "helix_angle_rad",
    "internal_friction_from_dem_deg",
    "psi_w",
    "scene_from_dict",
    "sweep_scene",
    "taper_coefficients",
    "thesis_sweep",
]
