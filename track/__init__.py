"""track: the annealed particle filter, sequences, evaluation and the synthetic benchmark (stage two).

Importing is cheap: submodules are imported on use. ``track`` imports from ``recon``, never the reverse.
"""
