"""numba kernels of the stereo stage (private: call them through the validated public modules).

Conventions: images are float32 (H, W) grey levels, NaN where a pixel is unknown (outside the
rectified field, masked). A window touching an unknown pixel or leaving the image has no value
(NaN). Each kernel has a plain numpy reference in tests/stereo/.

One module per algorithm: windows (sliding sums), interest (the interest operator), curves (the
plain and shiftable correlators and their structured search), strip (the production correlator),
peaks (hypotheses from match curves), hypotheses (the left-right check, rows), triangulate, remap
(the bilinear remap). A hand-written vector kernel's lanes live in a *_lanes module (numba
intrinsics over stereogrid.simd.llvm) and their plain @njit twins, with the same names and values,
in the matching *_twins module; each driver is built twice, once over each (stereogrid.simd
chooses which one runs, at the public API).
"""
