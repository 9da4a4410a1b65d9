"""stereogrid pipeline: the camera, stereo and grid cores in one process (batch mapping), the map
evaluation against the exact ground truth and an SGBM + OctoMap baseline, and the bus runner
behind `make demo` and `stereogrid bench pipeline`.

    from stereogrid.pipeline import Mapper, PipelineConfig, parse_grid
    src = open_source("sim:office", seed=0)
    cfg = PipelineConfig()
    mapper = Mapper(src.rig, parse_grid("auto", src, cfg), cfg)
    for pair in src:
        mapper.add_pair(pair)
"""

from stereogrid.pipeline.config import PipelineConfig, defaults_for
from stereogrid.pipeline.core import STAGES, Mapper, MapRun, PipelineError, Step, map_pairs
from stereogrid.pipeline.evaluate import dilate1, heldout_scores, score_map
from stereogrid.pipeline.grids import GridSpecError, parse_grid

__all__ = [
    "STAGES",
    "GridSpecError",
    "MapRun",
    "Mapper",
    "PipelineConfig",
    "PipelineError",
    "Step",
    "defaults_for",
    "dilate1",
    "heldout_scores",
    "map_pairs",
    "parse_grid",
    "score_map",
]
