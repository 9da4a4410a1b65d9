"""stereogrid pipeline: camera → stereo → grid cores in one process, and their evaluation."""
