"""recon: the body model, the cameras and the template (stage one).

Modules: ``skeleton`` (25 DOF, limits, batched FK), ``skinning`` (SSD), ``shape`` (proportions),
``template`` (file format, PLY/GLB), ``generic`` (the MakeHuman asset), ``camera``,
``calibration`` (EasyMocap, Anipose, Middlebury), ``raster`` (numba z-buffer), ``silhouette``,
``capture``, ``voxels`` (octree voxel colouring), ``register``, ``bake``, ``quality``, ``build``,
``errors``, ``fileio`` (atomic writes), ``cli``.

Importing is cheap: submodules are imported on use (``from recon import skeleton``); numba
kernels compile on first call and are cached.
"""

import os as _os

# numba tries TBB first and warns on every run when the installed TBB is too old; OpenMP first,
# then numba's own work queue, then TBB (set before numba is imported; a user's setting wins)
_os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp workqueue tbb")
# OpenMP's worker threads otherwise spin after each parallel kernel and take the 2 cores from
# OpenBLAS and OpenCV, whose own threads spin too: the tracker's frame took 11 s instead of 7.6
# (and 5.4-6 with BLAS on one thread inside the tracker, track.apf) on a 2-core machine
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.2.0"
