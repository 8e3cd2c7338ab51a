"""track: sequences, the synthetic benchmark and the annealed particle filter (stage two).

Modules: ``sequence``, ``importer`` (`track import`), ``user_capture`` (a synthetic take stripped to what a user has), ``posefile`` (CSV), ``bvh`` (the format), ``bvh_poses`` (25-DOF poses as BVH), ``trc``, ``motion`` (retargeting, walk), ``synth``,
``overview``, ``gl``; the tracker: ``temporal`` (first layer), ``sampling`` (gradual sampling),
``render`` (particles x cameras), ``likelihood`` (MI, silhouette), ``energy``, ``annealing``,
``refine`` (local search after the last layer), ``apf`` (Algorithm 1), ``autostart`` (the first pose from the silhouettes), ``records`` and ``run`` (resumable tracking); ``evaluate``, ``demo``, ``cli``.

Importing is cheap: submodules are imported on use. ``track`` imports from ``recon``, never the reverse.
"""

from recon import __version__  # noqa: E402  (one version for the package)

__all__ = ["__version__"]
