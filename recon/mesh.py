"""Mesh helpers both stages use: vertex normals and barycentrics of surface points (decimation
is ``recon.decimate``)."""
from __future__ import annotations

import numpy as np

from .arrays import checked


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals of a triangle mesh ``vertices (V, 3)``, ``faces (F, 3)``
    (trimesh's definition; a vertex in no face gets a zero normal)."""
    import trimesh

    v = checked("vertices", vertices, ("V", 3), dtype=np.float64)
    f = checked("faces", faces, ("F", 3), dtype=np.int64)
    return np.asarray(trimesh.Trimesh(v, f, process=False).vertex_normals)


def surface_barycentrics(vertices: np.ndarray, faces: np.ndarray, tri: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) barycentric weights of ``points (N, 3)`` on triangles ``tri (N,)`` of the mesh (the
    closest points a proximity query found), clipped to the triangle and summing to 1."""
    import trimesh

    V, F = np.asarray(vertices, np.float64), np.asarray(faces)
    b = np.clip(trimesh.triangles.points_to_barycentric(V[F[tri]], np.asarray(points, np.float64)), 0, None)
    return b / np.maximum(b.sum(1, keepdims=True), 1e-12)


def vertex_adjacency(n_vertices: int, faces: np.ndarray):
    """(V, V) scipy CSR, float: 1 between two vertices that share an edge of ``faces``, 0 elsewhere
    (the diagonal too)."""
    import scipy.sparse as sp

    F = np.asarray(faces, np.int64)
    e = np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.vstack([e, e[:, ::-1]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices)).tocsr()
    A.data[:] = 1.0
    return A
