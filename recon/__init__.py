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

__version__ = "0.2.0"
