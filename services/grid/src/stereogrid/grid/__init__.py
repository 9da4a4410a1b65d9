"""stereogrid grid service: stereo sensor models, evidence-ray throwing, forgetting, snapshots,
persistence and exports (the report's volsense and wrapfish, and its future work on forgetting).

    from stereogrid.grid import GridSpec, EvidenceGrid, SensorModel
    spec = GridSpec(origin=(0, -3, 0), cell_size=6 / 256, dims=(256, 256, 64))
    grid = EvidenceGrid(spec)
    model = SensorModel(focal_px=665.0, baseline_m=0.156, window_px=7)
    grid.insert_stereo(left_origin, right_origin, endpoints, weights, disparities, model)
    grid.probability(points); grid.classify(0.7, 0.3); grid.save("map.sggrid")

Evidence is int16 log-odds, EVIDENCE_SCALE (256) units per nat; 0 = no evidence.
"""

from stereogrid.geometry.grid_spec import BYTES_PER_CELL, EXAMPLES, GridSpec
from stereogrid.grid.grid import (
    EvidenceGrid,
    Forgetting,
    InsertStats,
    RayPlan,
    load_grid,
    plan_model_rays,
    traverse,
)
from stereogrid.grid.model import EVIDENCE_SCALE, ModelTables, SensorModel, log_odds_to_units
from stereogrid.grid.persist import CheckpointError, save_grid

__all__ = [
    "BYTES_PER_CELL",
    "EVIDENCE_SCALE",
    "EXAMPLES",
    "CheckpointError",
    "EvidenceGrid",
    "Forgetting",
    "GridSpec",
    "InsertStats",
    "ModelTables",
    "RayPlan",
    "SensorModel",
    "load_grid",
    "log_odds_to_units",
    "plan_model_rays",
    "save_grid",
    "traverse",
]
