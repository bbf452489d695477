"""Opens empose's glTF exports in Blender (the `bpy` wheel) and reports what Blender
made of them: meshes, armature bones, animation frames, and where a posed joint
lands. Tool-time only: `python3 -m venv V && V/bin/pip install bpy &&
V/bin/python scripts/blender-check.py FILE.glb...`."""
import json
import sys

import bpy

for path in sys.argv[1:]:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=path)
    # Skinned meshes only (the importer adds an "Icosphere" to draw bones with).
    meshes = [o for o in bpy.data.objects if o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers)]
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    out = {"file": path, "meshes": len(meshes), "armatures": len(arms)}
    if meshes:
        out["vertices"] = len(meshes[0].data.vertices)
        out["vertex_groups"] = len(meshes[0].vertex_groups)
    if arms:
        arm = arms[0]
        out["bones"] = len(arm.data.bones)
        if bpy.data.actions:
            act = bpy.data.actions[0]
            out["action"] = act.name
            out["frame_range"] = list(act.frame_range)
        scene = bpy.context.scene
        heads = {}
        for f in (int(scene.frame_start), int(scene.frame_end)):
            scene.frame_set(f)
            heads[f] = {b.name: [round(v, 4) for v in (arm.matrix_world @ b.head)] for b in arm.pose.bones if b.name in ("Head", "LeftHand", "RightFoot")}
        out["joint_heads"] = heads
    print(json.dumps(out))
