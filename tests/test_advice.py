"""The first frame's advice (``track.advice``): a part drawn in the background's colours is named,
a plain capture gets no warning, and a likelihood with the silhouette is not warned."""
import warnings

import numpy as np
import pytest

from recon.skeleton import SEGMENT_INDEX
from track.advice import part_contrast, warn_low_contrast
from track.motion import fit_poses
from track.sequence import open_sequence


def test_legs_in_the_background_s_colours_are_named_and_plain_ones_are_not(synth_seq, built):
    root, _ = synth_seq
    seq = open_sequence(root)
    template, _ = built
    pose = fit_poses(template.skeleton, seq.gt_joints[:1])[0][0]
    bgs = [seq.background(i) for i in range(4)]
    plain = part_contrast(template, seq.cameras, bgs, pose)
    assert min(np.nanmedian(v) for v in plain.values()) > 15          # the suite's subject stands out everywhere
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert warn_low_contrast(template, seq.cameras, bgs, pose, "mi") == []
    # the legs painted in the background's colour where camera 0 sees them: the floor behind them
    V = template.posed_vertices(pose[None])[0]
    legs = np.isin(np.argmax(template.weights, 1), [SEGMENT_INDEX[s] for s in ("l_thigh", "l_shin", "r_thigh", "r_shin")])
    uv = seq.cameras[0].project(V[legs])
    x = np.clip(np.rint(uv[:, 0]).astype(int), 0, seq.cameras[0].width - 1)
    y = np.clip(np.rint(uv[:, 1]).astype(int), 0, seq.cameras[0].height - 1)
    colors = template.colors.copy()
    colors[legs] = bgs[0][y, x]
    grey = template.__class__(template.vertices, template.faces, colors, template.weights, template.skeleton)
    dull = part_contrast(grey, seq.cameras, bgs, pose)
    assert np.nanmedian(dull["l_shin"]) < 0.5 * np.nanmedian(plain["l_shin"]) and dull["l_shin"][0] < 3
    with pytest.warns(UserWarning, match=r"l_shin.*mi\+silhouette"):
        low = warn_low_contrast(grey, seq.cameras, bgs, pose, "mi")
    assert {"l_shin", "r_shin"} <= set(low) and "torso" not in low and "head" not in low
    with warnings.catch_warnings():
        warnings.simplefilter("error")                                 # the silhouette sees them: no word
        assert warn_low_contrast(grey, seq.cameras, bgs, pose, "mi+silhouette") == []
