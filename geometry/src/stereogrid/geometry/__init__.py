"""stereogrid.geometry: one definition of each geometric thing every service shares (camera models,
stereo rigs, rigid transforms, rectification). Pure numpy; no zenoh, rerun or protobuf."""

from stereogrid.geometry.grid_spec import GridSpec as GridSpec
