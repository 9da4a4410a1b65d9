"""The grid contract (proto/contracts/grid.md) with OctoMap in place of our evidence rays:
`stereogrid grid-octomap`.

The grid node (GridNode) with an OctomapGrid where it keeps its EvidenceGrid: the same keys,
parts, pose corrections, rejections, GridUpdate / GridSnapshot messages and snapshot procedure;
each sensing goes into the octree with OctoMap's insertPointCloud (octomap_grid.py). Snapshots
carry the tree's log-odds in our int16 units. Not supported: forgetting (OctoMap has none) and
checkpoints; both are refused with a sentence. Its NodeStatus metrics name how its cells are
classified (`classify_occupied_units`, `classify_free_units`: OctoMap's own 0.5 threshold), so a
consumer that scores maps can score it by its own rule.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from stereogrid.grid.config import GridNodeConfig
from stereogrid.grid.grid import Forgetting
from stereogrid.grid.node import GridNode
from stereogrid.grid.octomap_grid import CLASSIFY_UNITS, OctomapGrid, OctomapSettings
from stereogrid.runtime import recording
from stereogrid.runtime.node import NodeConfig

log = logging.getLogger("stereogrid.grid.octomap")


@dataclass
class OctomapNodeConfig(GridNodeConfig):
    forgetting: Forgetting = field(default_factory=Forgetting)  # off: OctoMap does not forget
    octomap: OctomapSettings = field(default_factory=OctomapSettings)

    def validate(self) -> None:
        super().validate()
        self.octomap.validate()
        if self.forgetting.enabled:
            raise ValueError("grid-octomap: OctoMap does not forget; set forgetting.enabled=false")
        if self.checkpoint_path:
            raise ValueError(
                "grid-octomap: checkpoints are not supported; leave checkpoint_path empty"
            )


class OctomapGridNode(GridNode):
    service = "grid"

    def __init__(self, config: NodeConfig, settings: OctomapNodeConfig | None = None):
        super().__init__(config, settings or OctomapNodeConfig())

    def warm_up(self) -> None:
        self.grid = self._restore()
        # one scan on a scratch tree: pyoctomap's first call loads what it needs now
        scratch = OctomapGrid(self.spec, self.cfg.octomap, self.model.max_range_m)
        c = np.asarray(self.spec.origin) + np.asarray(self.spec.dims) * self.spec.cell_size / 2
        scratch.insert_stereo(c, c, c[None] + 0.3, [1.0], [1.0], self.model)
        scratch.data  # noqa: B018 - rasterise once
        self.metrics.update(
            grid_cells=float(self.spec.n_cells),
            classify_occupied_units=CLASSIFY_UNITS[0],
            classify_free_units=CLASSIFY_UNITS[1],
        )

    def _restore(self) -> OctomapGrid:
        return OctomapGrid(self.spec, self.cfg.octomap, self.model.max_range_m)

    def _new_grid(self) -> OctomapGrid:
        return self._restore()

    def _log_model_picture(self) -> None:
        """No sensor-model picture: OctoMap's model is a hit and a miss probability."""

    def _log_rerun(self) -> None:
        import rerun as rr

        view = self.grid.copy()
        cells = np.argwhere(view.data >= CLASSIFY_UNITS[0])
        xyz = self.spec.cell_to_world(cells).astype(np.float32)
        self.rec.log(
            "world/grid/occupied",
            rr.Boxes3D(
                centers=xyz, half_sizes=np.full((len(xyz), 3), self.spec.cell_size / 2, np.float32)
            ),
        )
        counts = view.counts()
        for key, value in counts.items():
            recording.log_stat(self.rec, "grid", f"{key}_cells", value)
        self.metrics.update({f"{k}_cells": float(v) for k, v in counts.items()})
        self.metrics["octree_leaves"] = float(self.grid.leaves())
        self._dirty_rerun = False
