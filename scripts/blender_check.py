"""What Blender makes of our exports: run under Blender's Python, prints one JSON object per file.

    blender --background --python scripts/blender_check.py -- FILE.glb FILE.obj ...
    BLENDER_PYTHON scripts/blender_check.py FILE.glb ...        # a Python with the bpy module

Each file is imported into an empty scene (the glTF importer for .glb/.gltf, the OBJ importer
for .obj). Printed per file: the meshes (less the bones' display shapes; vertices, faces, UV layers,
and the mean colour of the texture at every face corner's UV), the armatures and their
bones, the actions with their frame range, and for every material the images that feed its
Principled BSDF's Base Color (name, size, the mean RGB of the pixels Blender loaded and the RGB
of the image's top-left pixel, 0-255), so a
caller can check that the texture arrived and is the one written. ``tests/test_blender.py`` runs
it where a Blender is found.
"""
import json
import sys

import bpy


def _images_feeding(material):
    """Image texture nodes linked into a Principled BSDF's Base Color (directly or through nodes)."""
    if not material or not material.use_nodes:
        return []
    tree = material.node_tree
    out = []
    for node in tree.nodes:
        if node.type != "BSDF_PRINCIPLED":
            continue
        stack = [link.from_node for link in node.inputs["Base Color"].links]
        seen = set()
        while stack:
            n = stack.pop()
            if n.name in seen:
                continue
            seen.add(n.name)
            if n.type == "TEX_IMAGE" and n.image is not None:
                out.append(n.image)
            for inp in n.inputs:
                stack.extend(link.from_node for link in inp.links)
    return out


def _uv_sampled_mean(me, img):
    """The mean RGB (0-255) of ``img`` at every face corner's UV (nearest texel, Blender's v up):
    what the surface shows, averaged, so a UV flip or a wrong layer changes it."""
    w, h = img.size
    px = img.pixels[:]
    uv = me.uv_layers.active.data
    acc, n = [0.0, 0.0, 0.0], 0
    for loop in range(len(uv)):
        u, v = uv[loop].uv
        x = min(max(int(u * w), 0), w - 1)
        y = min(max(int(v * h), 0), h - 1)
        i = (y * w + x) * 4
        for c in range(3):
            acc[c] += px[i + c]
        n += 1
    return [round(a / max(n, 1) * 255.0, 2) for a in acc]


def report(path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if path.lower().endswith((".glb", ".gltf")):
        bpy.ops.import_scene.gltf(filepath=path)
    elif path.lower().endswith(".obj"):
        bpy.ops.wm.obj_import(filepath=path)
    else:
        raise SystemExit(f"error: {path}: not a .glb, .gltf or .obj file")
    meshes, armatures, materials = [], [], {}
    # the glTF importer adds a sphere as the bones' display shape: not part of the file's content
    shapes = {pb.custom_shape.name for ob in bpy.data.objects if ob.type == "ARMATURE"
              for pb in ob.pose.bones if pb.custom_shape is not None}
    for ob in bpy.data.objects:
        if ob.type == "MESH" and ob.name not in shapes:
            me = ob.data
            entry = {"name": ob.name, "vertices": len(me.vertices), "faces": len(me.polygons),
                     "uv_layers": [uv.name for uv in me.uv_layers]}
            for slot in ob.material_slots:
                if slot.material is not None:
                    materials[slot.material.name] = slot.material
                    imgs = _images_feeding(slot.material)
                    if imgs and me.uv_layers.active is not None:
                        entry["uv_sampled_mean_rgb"] = _uv_sampled_mean(me, imgs[0])
            meshes.append(entry)
        elif ob.type == "ARMATURE":
            armatures.append({"name": ob.name, "bones": len(ob.data.bones)})
    mats = []
    for name, m in sorted(materials.items()):
        images = []
        for img in _images_feeding(m):
            w, h = img.size
            px = list(img.pixels[:])          # RGBA floats, 0-1, bottom row first
            n = w * h
            mean = [round(sum(px[c::4]) / max(n, 1) * 255.0, 2) for c in range(3)] if n else None
            top_left = [round(v * 255.0, 2) for v in px[(h - 1) * w * 4:(h - 1) * w * 4 + 3]] if n else None
            images.append({"name": img.name, "size": [w, h], "mean_rgb": mean, "top_left_rgb": top_left})
        mats.append({"name": name, "base_color_images": images})
    actions = [{"name": a.name, "frames": [float(a.frame_range[0]), float(a.frame_range[1])]} for a in bpy.data.actions]
    return {"file": path, "blender": bpy.app.version_string, "meshes": meshes, "armatures": armatures,
            "materials": mats, "actions": actions}


def main(argv):
    files = argv[argv.index("--") + 1:] if "--" in argv else argv[1:]
    for path in files:
        print(json.dumps(report(path)), flush=True)


if __name__ == "__main__":
    main(sys.argv)
