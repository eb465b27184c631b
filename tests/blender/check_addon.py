"""Run inside Blender (tests/test_blender.py starts it headless): install the add-on zip,
load a controlmat material folder onto a sphere, check the node tree (nodes, links, colour
spaces, displacement scale), render 64x64 with Cycles on the CPU, and check the pixels.
With CONTROLMAT and MODEL given, the panel's capture command (the add-on's own
capture_command, with the preferences set) runs once with that model and the material it
makes is built as well. Arguments after ``--``: ZIP MATERIAL_DIR OUT.png EXPECTED_SCALE
[SIZE [CONTROLMAT MODEL PHOTO]] (SIZE: the render's side, 64 by default;
docs/img/blender-sphere.png is this script at 320 over a capture made by `controlmat demo`)."""

import sys

import bpy

args = sys.argv[sys.argv.index("--") + 1:]
zip_path, folder, out_png, scale = args[:4]
size = int(args[4]) if len(args) > 4 else 64
capture_args = args[5:8]
bpy.ops.preferences.addon_install(filepath=zip_path, overwrite=True)
bpy.ops.preferences.addon_enable(module="controlmat_blender")
assert "controlmat_blender" in bpy.context.preferences.addons, "the add-on did not enable"

bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.preferences.addon_enable(module="controlmat_blender")
bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=24)
sphere = bpy.context.active_object
result = bpy.ops.controlmat.load(directory=folder)
assert result == {"FINISHED"}, result
mat = sphere.active_material
assert mat is not None and mat.use_nodes, "no material on the sphere"
nodes = mat.node_tree.nodes
kinds = sorted(n.bl_idname for n in nodes)
assert kinds.count("ShaderNodeTexImage") == 6, kinds
for kind in ("ShaderNodeBsdfPrincipled", "ShaderNodeNormalMap", "ShaderNodeDisplacement", "ShaderNodeOutputMaterial"):
    assert kind in kinds, (kind, kinds)
bsdf = next(n for n in nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
out = next(n for n in nodes if n.bl_idname == "ShaderNodeOutputMaterial")


def source(socket):
    assert socket.is_linked, f"{socket.node.name}.{socket.name} is not connected"
    return socket.links[0].from_node


spaces = {}
for sock in ("Base Color", "Roughness", "Metallic", "Alpha"):
    tex = source(bsdf.inputs[sock])
    assert tex.bl_idname == "ShaderNodeTexImage", (sock, tex.bl_idname)
    spaces[sock] = tex.image.colorspace_settings.name
assert spaces == {"Base Color": "sRGB", "Roughness": "Non-Color", "Metallic": "Non-Color", "Alpha": "Non-Color"}, spaces
nmap = source(bsdf.inputs["Normal"])
assert nmap.bl_idname == "ShaderNodeNormalMap" and nmap.space == "TANGENT"
assert source(nmap.inputs["Color"]).image.colorspace_settings.name == "Non-Color"
disp = source(out.inputs["Displacement"])
assert disp.bl_idname == "ShaderNodeDisplacement"
assert abs(disp.inputs["Scale"].default_value - float(scale)) < 1e-6, (disp.inputs["Scale"].default_value, scale)
assert source(disp.inputs["Height"]).image.colorspace_settings.name == "Non-Color"
assert mat.blend_method != "HASHED", "an opaque material was set to alpha blending"

scene = bpy.context.scene
scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = 8 if size <= 64 else 64
scene.cycles.use_denoising = False  # Debian's build has no OpenImageDenoise
scene.render.resolution_x = scene.render.resolution_y = size
scene.render.resolution_percentage = 100
scene.render.filepath = out_png
bpy.ops.object.camera_add(location=(0, -3.2, 0), rotation=(1.5708, 0, 0))
scene.camera = bpy.context.active_object
bpy.ops.object.light_add(type="SUN", rotation=(0.8, 0, 0.4))  # from above the camera
bpy.context.active_object.data.energy = 4.0
world = bpy.data.worlds.new("w")
world.use_nodes = True
world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.5
scene.world = world
bpy.ops.render.render(write_still=True)
img = bpy.data.images.load(out_png)
px = list(img.pixels)
rgb = [v for i, v in enumerate(px) if i % 4 != 3]
mean = sum(rgb) / len(rgb)
var = sum((v - mean) ** 2 for v in rgb) / len(rgb)
assert all(v == v for v in rgb), "NaN pixels"
assert 0.02 < mean < 0.98 and var > 1e-4, (mean, var)
if capture_args:  # the panel's capture, run to the end without the modal loop (none in background mode)
    import subprocess
    import tempfile
    from pathlib import Path

    import controlmat_blender

    exe, model, photo = capture_args
    prefs = bpy.context.preferences.addons["controlmat_blender"].preferences
    prefs.executable, prefs.model = exe, model
    s = bpy.context.scene.controlmat
    s.photo, s.size, s.tileable, s.seed = photo, "256", True, 3
    out = Path(tempfile.mkdtemp())
    cmd = controlmat_blender.capture_command(bpy.context, exe, Path(photo), out)
    assert cmd[-1] == "--tileable" and "--model" in cmd and "256" in cmd, cmd
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    captured = controlmat_blender.build_material(out / Path(photo).stem, sphere)
    assert sphere.active_material == captured and len(captured.node_tree.nodes) > 8
print(f"controlmat add-on check passed: mean {mean:.3f}, variance {var:.4f}")
