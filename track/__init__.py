"""track: sequences, the synthetic benchmark and the annealed particle filter (stage two).

Modules: ``sequence``, ``posefile`` (CSV), ``bvh``, ``motion`` (retargeting, walk), ``synth``,
``overview``, ``render`` (particles x cameras), ``likelihood`` (MI, silhouette), ``apf``
(Algorithm 1 with gradual sampling), ``run`` (resumable tracking), ``evaluate``, ``demo``, ``cli``.

Importing is cheap: submodules are imported on use. ``track`` imports from ``recon``, never the reverse.
"""
