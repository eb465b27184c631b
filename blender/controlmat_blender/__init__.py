"""controlmat for Blender: capture a PBR material from a photo with the installed
`controlmat capture`, or load a controlmat output folder, as a Principled BSDF material on
the active object.

The panel is in the Shader Editor's sidebar (N), tab "controlmat". The capture runs in a
subprocess (the path to `controlmat` is set in the add-on's preferences), shows its progress
in the status bar and can be cancelled with Esc (the command then exits leaving nothing
half-written). Supports Blender 3.4 or newer.
"""

bl_info = {
    "name": "controlmat",
    "author": "controlmat developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "Shader Editor > Sidebar > controlmat",
    "description": "Tileable PBR materials from one photograph (ControlMat), or from a controlmat output folder",
    "category": "Material",
}

import json  # noqa: E402
import os  # noqa: E402
import queue  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
from pathlib import Path  # noqa: E402

import bpy  # noqa: E402
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty  # noqa: E402

PROGRESS = re.compile(rb"(\d{1,3})%\|")
SIZES = [(s, s, f"{s} px on the longer side") for s in ("256", "512", "1024", "2048")]


# --------------------------------------------------------------------------- the material
def _image(nodes, folder: Path, file: str, non_color: bool, location):
    node = nodes.new("ShaderNodeTexImage")
    node.location = location
    node.image = bpy.data.images.load(str(folder / file), check_existing=True)
    node.image.colorspace_settings.name = "Non-Color" if non_color else "sRGB"
    return node


def _has_cutouts(image) -> bool:
    """Whether an opacity image holds pixels clearly below 1 (more than 0.1% under 0.5), as
    controlmat's own exports decide alpha blending (about 65,000 pixels sampled; no numpy,
    which Debian's Blender lacks)."""
    px = image.pixels[:]
    ch = max(1, image.channels)
    step = max(1, (len(px) // ch) // 65536)
    red = px[0 :: ch * step]
    return sum(1 for v in red if v < 0.5) > 1e-3 * len(red)


def build_material(folder: str | os.PathLike, obj=None, name: str | None = None):
    """A Principled BSDF material from a controlmat material folder (material.json and its
    maps), assigned to ``obj`` (default: the active object) when there is one. Basecolor in
    sRGB; normal through a Normal Map node (OpenGL, Blender's own convention); roughness,
    metallic, opacity and height as Non-Color; opacity into Alpha; height into a
    Displacement node scaled by material.json's ``displacement_scale``."""
    folder = Path(bpy.path.abspath(str(folder)))
    meta_path = folder / "material.json"
    if not meta_path.is_file():
        raise ValueError(f"{folder}: not a controlmat material folder (no material.json)")
    meta = json.loads(meta_path.read_text())
    maps = {role: v["file"] for role, v in meta["maps"].items()}
    if meta.get("normal_convention", "gl") != "gl":
        raise ValueError(f"{folder}: normals are {meta['normal_convention']}; write them as OpenGL (controlmat convert)")
    mat = bpy.data.materials.new(name or folder.name)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    out.location = (600, 0)
    bsdf = nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.location = (250, 0)
    links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    coord = nodes.new("ShaderNodeTexCoord")
    coord.location = (-900, 0)
    y = 400
    textures = {}
    for role in ("basecolor", "roughness", "metallic", "normal", "opacity", "height"):
        if role in maps:
            textures[role] = tex = _image(nodes, folder, maps[role], role != "basecolor", (-500, y))
            links.new(coord.outputs["UV"], tex.inputs["Vector"])
            y -= 280
    if "basecolor" in textures:
        links.new(textures["basecolor"].outputs["Color"], bsdf.inputs["Base Color"])
    for role, socket in (("roughness", "Roughness"), ("metallic", "Metallic")):
        if role in textures:
            links.new(textures[role].outputs["Color"], bsdf.inputs[socket])
    if "normal" in textures:
        nmap = nodes.new("ShaderNodeNormalMap")
        nmap.location = (-150, -400)
        nmap.space = "TANGENT"
        links.new(textures["normal"].outputs["Color"], nmap.inputs["Color"])
        links.new(nmap.outputs["Normal"], bsdf.inputs["Normal"])
    if "opacity" in textures:
        links.new(textures["opacity"].outputs["Color"], bsdf.inputs["Alpha"])
        if _has_cutouts(textures["opacity"].image):
            mat.blend_method = "HASHED"
    if "height" in textures:
        disp = nodes.new("ShaderNodeDisplacement")
        disp.location = (250, -500)
        disp.inputs["Midlevel"].default_value = float(meta.get("height", {}).get("mid_level", 0.5))
        disp.inputs["Scale"].default_value = float(meta.get("height", {}).get("displacement_scale", 0.02))
        links.new(textures["height"].outputs["Color"], disp.inputs["Height"])
        links.new(disp.outputs["Displacement"], out.inputs["Displacement"])
    obj = obj if obj is not None else bpy.context.active_object
    if obj is not None and hasattr(obj.data, "materials"):
        if obj.data.materials:
            obj.data.materials[0] = mat
        else:
            obj.data.materials.append(mat)
    return mat


# --------------------------------------------------------------------------- preferences and settings
class ControlmatPreferences(bpy.types.AddonPreferences):
    bl_idname = __name__

    executable: StringProperty(
        name="controlmat command", subtype="FILE_PATH", default="controlmat",
        description="the installed `controlmat` (for example .venv/bin/controlmat of a checkout)")
    model: StringProperty(name="model folder", subtype="DIR_PATH", default="",
                          description="a model bundle for --model (empty: the shipped model)")

    def draw(self, context):
        self.layout.prop(self, "executable")
        self.layout.prop(self, "model")


class ControlmatSettings(bpy.types.PropertyGroup):
    photo: StringProperty(name="Photo", subtype="FILE_PATH", description="a photo of a flat material")
    size: EnumProperty(name="Size", items=SIZES, default="512")
    tileable: BoolProperty(name="Tileable", default=True)
    seed: IntProperty(name="Seed", default=0, min=0)
    output: StringProperty(name="Output folder", subtype="DIR_PATH", default="",
                           description="where the material folder goes (empty: a temporary folder)")
    folder: StringProperty(name="Material folder", subtype="DIR_PATH",
                           description="a controlmat output folder (with material.json)")


def _executable(context) -> str:
    prefs = context.preferences.addons[__name__].preferences
    exe = bpy.path.abspath(prefs.executable) if os.sep in prefs.executable else shutil.which(prefs.executable)
    if not exe or not Path(exe).exists():
        raise FileNotFoundError(f"controlmat not found ({prefs.executable!r}): set its path in the add-on's preferences")
    return exe


def capture_command(context, exe: str, photo: Path, out: Path) -> list[str]:
    """The `controlmat capture` command line for the panel's settings."""
    s = context.scene.controlmat
    cmd = [exe, "capture", str(photo), "-o", str(out), "--size", s.size, "--seed", str(s.seed), "--overwrite",
           "--no-preview"]
    model = context.preferences.addons[__name__].preferences.model
    if model:
        cmd += ["--model", bpy.path.abspath(model)]
    if s.tileable:
        cmd.append("--tileable")
    return cmd


# --------------------------------------------------------------------------- operators
class CONTROLMAT_OT_capture(bpy.types.Operator):
    """Capture a material from the photo with controlmat and put it on the active object"""

    bl_idname = "controlmat.capture"
    bl_label = "Capture"

    _proc = None
    _timer = None

    def invoke(self, context, event):
        s = context.scene.controlmat
        photo = Path(bpy.path.abspath(s.photo))
        if not photo.is_file():
            self.report({"ERROR"}, f"no such photo: {photo}")
            return {"CANCELLED"}
        try:
            exe = _executable(context)
        except FileNotFoundError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.out = Path(bpy.path.abspath(s.output)) if s.output else Path(tempfile.mkdtemp(prefix="controlmat-"))
        self.result = self.out / photo.stem
        cmd = capture_command(context, exe, photo, self.out)
        self._proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self._lines: queue.Queue = queue.Queue()
        self._err = b""
        threading.Thread(target=self._read, daemon=True).start()
        self._timer = context.window_manager.event_timer_add(0.25, window=context.window)
        context.window_manager.progress_begin(0, 100)
        context.window_manager.modal_handler_add(self)
        context.workspace.status_text_set("controlmat: capturing (Esc to cancel)")
        return {"RUNNING_MODAL"}

    def _read(self):
        for chunk in iter(lambda: self._proc.stderr.read(256), b""):
            self._lines.put(chunk)

    def _finish(self, context):
        context.window_manager.event_timer_remove(self._timer)
        context.window_manager.progress_end()
        context.workspace.status_text_set(None)

    def modal(self, context, event):
        if event.type == "ESC":
            self._proc.terminate()  # SIGTERM: controlmat stops and leaves nothing half-written
            self._proc.wait()
            self._finish(context)
            self.report({"WARNING"}, "controlmat: capture cancelled")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        while not self._lines.empty():
            self._err = (self._err + self._lines.get())[-4096:]
        found = PROGRESS.findall(self._err)
        if found:
            pct = int(found[-1])
            context.window_manager.progress_update(pct)
            context.workspace.status_text_set(f"controlmat: capturing, {pct}% (Esc to cancel)")
        if self._proc.poll() is None:
            return {"PASS_THROUGH"}
        self._finish(context)
        if self._proc.returncode != 0:
            message = self._err.decode(errors="replace").strip().splitlines()
            self.report({"ERROR"}, f"controlmat failed: {message[-1] if message else self._proc.returncode}")
            return {"CANCELLED"}
        build_material(self.result)
        context.scene.controlmat.folder = str(self.result)
        self.report({"INFO"}, f"controlmat: material from {self.result}")
        return {"FINISHED"}


class CONTROLMAT_OT_load(bpy.types.Operator):
    """Build a material from a controlmat output folder and put it on the active object"""

    bl_idname = "controlmat.load"
    bl_label = "Load controlmat material"

    directory: StringProperty(subtype="DIR_PATH", default="")

    def execute(self, context):
        folder = self.directory or context.scene.controlmat.folder
        try:
            mat = build_material(folder)
        except (ValueError, OSError, KeyError, RuntimeError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"controlmat: material {mat.name}")
        return {"FINISHED"}


class CONTROLMAT_PT_panel(bpy.types.Panel):
    bl_label = "controlmat"
    bl_space_type = "NODE_EDITOR"
    bl_region_type = "UI"
    bl_category = "controlmat"

    @classmethod
    def poll(cls, context):
        return getattr(context.space_data, "tree_type", "") == "ShaderNodeTree"

    def draw(self, context):
        s, col = context.scene.controlmat, self.layout.column()
        col.label(text="Capture from a photo")
        for prop in ("photo", "size", "tileable", "seed", "output"):
            col.prop(s, prop)
        col.operator("controlmat.capture", icon="IMAGE_DATA")
        col.separator()
        col.label(text="Load an output folder")
        col.prop(s, "folder")
        col.operator("controlmat.load", icon="MATERIAL").directory = s.folder


CLASSES = (ControlmatPreferences, ControlmatSettings, CONTROLMAT_OT_capture, CONTROLMAT_OT_load, CONTROLMAT_PT_panel)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.controlmat = bpy.props.PointerProperty(type=ControlmatSettings)


def unregister():
    del bpy.types.Scene.controlmat
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
