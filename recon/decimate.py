"""Decimation of a template that carries its skinning weights, colours and texture along."""
from __future__ import annotations

import numpy as np

from .mesh import surface_barycentrics
from .settings import BUILD
from .template import Template
from .texture import transfer_texture


def decimate(template: Template, target_faces: int = BUILD.generic_faces, *, name: str | None = None) -> Template:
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
    bary = surface_barycentrics(template.vertices, template.faces, tri, closest)
    W = np.einsum("vk,vks->vs", bary, template.weights[template.faces[tri]])
    C = np.einsum("vk,vkc->vc", bary, template.colors[template.faces[tri]].astype(float))
    texture = None
    if template.texture is not None:
        texture = transfer_texture(template, v, f)
    return Template(v, f, np.clip(np.rint(C), 0, 255).astype(np.uint8), W / W.sum(1, keepdims=True),
                    template.skeleton, name=name or template.name,
                    meta=dict(template.meta, decimated_from=len(template.faces)), texture=texture)
