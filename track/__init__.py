"""track: sequences, the synthetic benchmark and the annealed particle filter (stage two).

Modules: ``sequence``, ``posefile`` (CSV), ``bvh``, ``motion`` (retargeting, walk), ``synth``,
``overview``, ``gl``; the tracker: ``temporal`` (first layer), ``sampling`` (gradual sampling),
``render`` (particles x cameras), ``likelihood`` (MI, silhouette), ``energy``, ``annealing``,
``refine`` (local search after the last layer), ``apf`` (Algorithm 1), ``records`` and ``run`` (resumable tracking); ``evaluate``, ``demo``, ``cli``.

Importing is cheap: submodules are imported on use. ``track`` imports from ``recon``, never the reverse.
"""
