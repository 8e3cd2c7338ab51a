import numpy as np

from recon.skeleton import DOF_INDEX, SEGMENT_INDEX


def test_rest_pose_gives_rest_vertices(template):
    V = template.posed_vertices(template.skeleton.rest_pose())
    assert V.shape == (1, template.n_vertices, 3)
    assert np.abs(V[0] - template.vertices).max() < 1e-6


def test_turning_one_bone_moves_only_its_vertices(template):
    p = template.skeleton.rest_pose()
    p[DOF_INDEX["r_elbow"]] = np.radians(60)
    V = template.posed_vertices(p)[0]
    moved = np.linalg.norm(V - template.vertices, axis=1)
    w = template.weights[:, SEGMENT_INDEX["r_forearm"]]
    assert moved[w == 0].max() < 1e-6               # vertices it does not weight stay put
    assert moved[w > 0.99].min() > 1.0              # its own vertices all move (mm)
    assert np.median(moved[w > 0.99]) > 100.0       # the hand travels a long way
    # a fully weighted vertex moves rigidly: distances among them are kept
    idx = np.flatnonzero(w > 1 - 1e-12)[:200]
    d0 = np.linalg.norm(template.vertices[idx, None] - template.vertices[None, idx], axis=-1)
    d1 = np.linalg.norm(V[idx, None] - V[None, idx], axis=-1)
    assert np.abs(d0 - d1).max() < 1e-6


def test_batch_of_poses(template, rng):
    P = np.repeat(template.skeleton.rest_pose()[None], 3, axis=0)
    P[1, DOF_INDEX["root_tx"]] += 250.0
    P[2, DOF_INDEX["l_knee"]] = 1.0
    V = template.posed_vertices(P)
    assert V.shape == (3, template.n_vertices, 3)
    assert np.allclose(V[1] - V[0], [250.0, 0, 0])
    assert np.allclose(V[0], template.vertices)
    before = template.vertices.copy()
    template.posed_vertices(P)
    assert np.array_equal(before, template.vertices)  # inputs untouched


def test_skinning_equals_blending_each_segment_transform_per_vertex(template, rng):
    """The one-product skinning (``skin_blended``) equals the textbook form: each vertex carried
    by every segment's affine map, the results mixed by its weights."""
    from recon.skinning import blend_matrix, skin_blended, skinning_matrices

    P = template.skeleton.rest_pose()[None] + rng.normal(0, 0.3, (4, 25))
    A = skinning_matrices(template.skeleton, P)                          # (N, S, 3, 4)
    idx = rng.choice(template.n_vertices, 300, replace=False)
    vh = np.c_[template.vertices[idx], np.ones(len(idx))]
    ref = np.einsum("vs,nsab,vb->nva", template.weights[idx], A, vh)
    fast = skin_blended(template.skeleton, blend_matrix(template.vertices, template.weights), P)
    assert fast.shape == (4, template.n_vertices, 3) and fast.flags["C_CONTIGUOUS"]
    assert np.abs(fast[:, idx] - ref).max() < 1e-9
    assert np.abs(fast[:, idx] - template.vertices[idx]).max() > 50      # the poses moved them
