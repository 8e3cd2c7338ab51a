"""recon: the body model, the cameras and the template (stage one).

Importing is cheap: submodules are imported on use (``from recon import skeleton``).
"""
__all__ = ["camera", "calibration", "skeleton", "skinning", "template", "generic", "errors", "fileio"]
