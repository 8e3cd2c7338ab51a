"""Mesh helpers both stages use: vertex normals and decimation that carries the skinning along."""
from __future__ import annotations

import numpy as np

from .template import Template


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals of a triangle mesh ``vertices (V, 3)``, ``faces (F, 3)``
    (trimesh's definition; a vertex in no face gets a zero normal)."""
    import trimesh

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"vertices must be (V, 3) and faces (F, 3), got {v.shape} and {f.shape}")
    return np.asarray(trimesh.Trimesh(v, f, process=False).vertex_normals)


def decimate(template: Template, target_faces: int = 8000, *, name: str | None = None) -> Template:
    """``template`` reduced to about ``target_faces`` faces by pymeshlab's quadric edge collapse;
    skinning weights and colours carried over by closest-point barycentrics, and a texture by a
    new atlas sampled from the old one (``recon.texture.transfer_texture``)."""
    import pymeshlab
    import trimesh

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(template.vertices, template.faces))
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(target_faces), preservenormal=True, preservetopology=True,
        optimalplacement=True, planarquadric=True, qualitythr=0.5, autoclean=True)
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    v, f = m.vertex_matrix(), m.face_matrix().astype(np.int64)
    src = trimesh.Trimesh(template.vertices, template.faces, process=False)
    closest, _, tri = trimesh.proximity.closest_point(src, v)
    bary = trimesh.triangles.points_to_barycentric(src.triangles[tri], closest)
    bary = np.clip(bary, 0, None)
    bary /= bary.sum(1, keepdims=True)
    W = np.einsum("vk,vks->vs", bary, template.weights[template.faces[tri]])
    C = np.einsum("vk,vkc->vc", bary, template.colors[template.faces[tri]].astype(float))
    texture = None
    if template.texture is not None:
        from .texture import transfer_texture

        texture = transfer_texture(template, v, f)
    return Template(v, f, np.clip(np.rint(C), 0, 255).astype(np.uint8), W / W.sum(1, keepdims=True),
                    template.skeleton, name=name or template.name,
                    meta=dict(template.meta, decimated_from=len(template.faces)), texture=texture)
