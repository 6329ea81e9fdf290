"""Load a powder output folder into Blender (4.x) as an animated point cloud and a smog volume.

powder writes, in its output folder DIR (``powder run SCENE --out DIR``):

- ``scene.toml``: the resolved scene (its ``name`` and ``[time] fps`` are read);
- ``particles/NNNN.ply``: one binary PLY per frame from 0001, one vertex per particle with
  ``x y z vx vy vz mass radius`` (float), ``kind`` (uchar: 0 grain, 1 dust) and ``id`` (uint,
  stable across frames);
- ``smog/NNNN.vdb``: OpenVDB float grid ``density`` (kg/m^3) and, when written, vec3s
  ``velocity`` (m/s), when the scene has smog.

What this makes, in a new collection named after the scene:

- ``<name>_particles``: a mesh of loose vertices, one per particle, with the point attributes
  ``velocity`` (vector, m/s), ``radius`` and ``mass`` (float), ``kind`` and ``id`` (int).
  A ``frame_change_pre`` handler loads the PLY of the current frame into it (frames outside
  the run hold the first or last one; a few parsed frames are cached). A Geometry Nodes
  modifier turns the vertices into a point cloud with Mesh to Points (radius from the
  ``radius`` attribute times the modifier's "Radius Scale" input) with one material whose
  shader reads ``kind``: sand for grains, a lighter dust look for kind 1 (a Blender 4.x
  point cloud takes one material for all its points). Cycles renders the points as spheres.
  Every attribute is carried onto the points; Cycles takes ``velocity`` for motion blur.
- ``<name>_smog``: a volume object on the VDB sequence, with a Principled Volume material
  reading ``density``; its Density input, 66.7 m^2/kg, turns kg/m^3 into extinction per
  metre as ``powder render`` does. The ``velocity`` grid drives motion blur when present.
- The scene's frame range becomes the frames found, and its fps the run's ``time.fps``.

powder's files are y-up; Blender is z-up. Both objects get the same +90 degree rotation
about X, (x, y, z) -> (x, -z, y), so the data stays exactly as written in object space
(positions and velocities alike) and both land upright together; move or scale them as a
pair.

Use it as
- an add-on: Preferences > Add-ons > Install from Disk (this file), then
  File > Import > powder output (folder);
- a script: ``blender -b -P import_powder.py -- DIR [--save OUT.blend] [--no-smog]
  [--radius-scale S] [--extinction K]`` (or ``python3 import_powder.py DIR ...`` with the
  ``bpy`` module);
- a module: ``import import_powder; import_powder.load(DIR)``.
"""

bl_info = {
    "name": "powder output",
    "author": "powder",
    "version": (0, 1, 0),
    "blender": (4, 0, 0),
    "location": "File > Import > powder output (folder)",
    "description": "Import a powder run: particles as an animated point cloud, smog as a VDB volume",
    "category": "Import-Export",
}

import atexit
import math
import os
import re
import sys
from collections import OrderedDict

import bpy
import numpy as np
from bpy.app.handlers import persistent

# Custom properties on the particles object tell the handler where its frames are.
PROP_DIR = "powder_dir"
PROP_FIRST = "powder_first_frame"
PROP_LAST = "powder_last_frame"
PROP_ROLE = "powder_role"  # "particles" or "smog"

ROTATION = (math.pi / 2.0, 0.0, 0.0)  # y-up -> z-up: (x, y, z) -> (x, -z, y)

# Mass extinction of smog, m^2/kg: light through L metres of smog of density rho keeps
# exp(-EXTINCTION rho L). The same flour-like value as `powder render`
# (powder_render::EXTINCTION), so Blender's smog is as thick as the preview's.
EXTINCTION = 66.7

# sRGB colours, turned linear for the shader.
GRAIN_COLOR = (0.76, 0.62, 0.42)
DUST_COLOR = (0.90, 0.85, 0.76)
SMOG_COLOR = (0.80, 0.74, 0.64)

_FRAME_FILE = re.compile(r"^(\d+)\.([A-Za-z0-9]+)$")


# ---------------------------------------------------------------------------------------
# Files


def _srgb_to_linear(c):
    return tuple(x / 12.92 if x <= 0.04045 else ((x + 0.055) / 1.055) ** 2.4 for x in c)


def resolve_dir(path):
    """The output folder for `path`: itself, or its parent when `path` is its particles/
    or smog/ subfolder (the file browser makes that an easy mistake)."""
    path = os.path.abspath(bpy.path.abspath(path))
    path = path.rstrip(os.sep) or os.sep
    if not os.path.isdir(os.path.join(path, "particles")):
        parent = os.path.dirname(path)
        if os.path.basename(path) in ("particles", "smog") and os.path.isdir(
            os.path.join(parent, "particles")
        ):
            return parent
    return path


def frame_files(folder, ext):
    """{frame number: path} of the NNNN.ext files in `folder` (empty when it is missing)."""
    out = {}
    if not os.path.isdir(folder):
        return out
    for name in os.listdir(folder):
        m = _FRAME_FILE.match(name)
        if m and m.group(2) == ext:
            out[int(m.group(1))] = os.path.join(folder, name)
    return dict(sorted(out.items()))


def read_scene(out_dir):
    """The few keys of DIR/scene.toml this needs: the scene's name and fps."""
    info = {"name": os.path.basename(out_dir.rstrip(os.sep)) or "powder", "fps": 30.0}
    path = os.path.join(out_dir, "scene.toml")
    if not os.path.isfile(path):
        return info
    try:
        import tomllib

        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except Exception as e:  # an unreadable scene.toml should not stop the particles
        print(f"powder import: {path}: {e}; using fps {info['fps']}", file=sys.stderr)
        return info
    if isinstance(doc.get("name"), str) and doc["name"]:
        info["name"] = doc["name"]
    fps = doc.get("time", {}).get("fps")
    if isinstance(fps, (int, float)) and fps > 0:
        info["fps"] = float(fps)
    return info


_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def read_ply(path):
    """The vertex table of a binary little-endian PLY as a numpy structured array."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ValueError(f"{path}: not a PLY file")
    nl = data.find(b"\n", end)
    header = data[:nl].decode("ascii", "replace").splitlines()
    fmt, count, fields, element = None, None, [], None
    for line in header:
        words = line.split()
        if not words:
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            element = words[1]
            if element == "vertex":
                count = int(words[2])
            elif count is None:
                raise ValueError(f"{path}: element {element} before vertex is not supported")
        elif words[0] == "property" and element == "vertex":
            if words[1] == "list":
                raise ValueError(f"{path}: list properties on vertices are not supported")
            fields.append((words[2], "<" + _PLY_TYPES[words[1]]))
    if fmt != "binary_little_endian" or count is None:
        raise ValueError(f"{path}: expected a binary_little_endian PLY with a vertex element")
    dtype = np.dtype(fields)
    arr = np.frombuffer(data, dtype=dtype, count=count, offset=nl + 1)
    missing = {"x", "y", "z"} - set(dtype.names)
    if missing:
        raise ValueError(f"{path}: vertex has no {sorted(missing)}")
    return arr


class _Cache:
    """The last few parsed frames, keyed by path and modification time."""

    def __init__(self, size=4):
        self.size = size
        self.items = OrderedDict()

    def get(self, path):
        key = (path, os.stat(path).st_mtime_ns)
        if key in self.items:
            self.items.move_to_end(key)
            return self.items[key]
        arr = read_ply(path)
        self.items[key] = arr
        while len(self.items) > self.size:
            self.items.popitem(last=False)
        return arr


_cache = _Cache()
_shown = {}  # mesh session_uid -> path of the frame now in it


# ---------------------------------------------------------------------------------------
# Particles


def _set_attr(mesh, name, kind, values):
    attr = mesh.attributes.get(name)
    if attr is not None and (attr.data_type != kind or attr.domain != "POINT"):
        mesh.attributes.remove(attr)
        attr = None
    if attr is None:
        attr = mesh.attributes.new(name=name, type=kind, domain="POINT")
    key = "vector" if kind == "FLOAT_VECTOR" else "value"
    attr.data.foreach_set(key, values.ravel())


def fill_mesh(mesh, arr):
    """Make `mesh` hold the particles of one frame: vertices and point attributes."""
    n = len(arr)
    if len(mesh.vertices) != n:
        mesh.clear_geometry()
        mesh.vertices.add(n)
    names = arr.dtype.names
    f32 = np.float32
    pos = np.empty((n, 3), f32)
    pos[:, 0], pos[:, 1], pos[:, 2] = arr["x"], arr["y"], arr["z"]
    mesh.vertices.foreach_set("co", pos.ravel())
    if {"vx", "vy", "vz"} <= set(names):
        vel = np.empty((n, 3), f32)
        vel[:, 0], vel[:, 1], vel[:, 2] = arr["vx"], arr["vy"], arr["vz"]
    else:
        vel = np.zeros((n, 3), f32)
    _set_attr(mesh, "velocity", "FLOAT_VECTOR", vel)
    for name in ("radius", "mass"):
        if name in names:
            _set_attr(mesh, name, "FLOAT", np.ascontiguousarray(arr[name], f32))
    for name in ("kind", "id"):
        if name in names:
            # uint ids past 2^31 wrap to negative ints; Blender has no unsigned attribute.
            _set_attr(mesh, name, "INT", np.ascontiguousarray(arr[name]).astype(np.int32))
    mesh.update()


def particle_frame_path(ob, frame):
    """The PLY that `ob` shows at scene frame `frame`: the file of that frame, holding the
    first or last frame outside the run, or the nearest earlier file across a gap."""
    folder = os.path.join(ob[PROP_DIR], "particles")
    first, last = int(ob.get(PROP_FIRST, 1)), int(ob.get(PROP_LAST, 1))
    f = min(max(int(frame), first), last)
    path = os.path.join(folder, f"{f:04d}.ply")
    if os.path.isfile(path):
        return path
    files = frame_files(folder, "ply")
    if not files:
        return None
    earlier = [k for k in files if k <= f]
    return files[earlier[-1] if earlier else next(iter(files))]


def update_particles(ob, frame, force=False):
    """Load frame `frame` into the particles object `ob` (no-op when it already shows it)."""
    path = particle_frame_path(ob, frame)
    if path is None:
        return False
    key = ob.data.session_uid
    if not force and _shown.get(key) == path:
        return False
    fill_mesh(ob.data, _cache.get(path))
    _shown[key] = path
    return True


@persistent
def powder_frame_change(scene, *_args):
    """frame_change_pre: every powder particles object in `scene` loads its frame. A
    subframe (one of motion blur's steps about the frame being rendered) keeps the frame
    loaded: Cycles blurs the points along their `velocity` attribute, so reading the
    neighbouring frames' files there would only cost time (and their particles are not
    in step with this frame's: particles come and go)."""
    if scene.frame_subframe != 0.0:
        return
    for ob in scene.objects:
        if ob.type == "MESH" and ob.get(PROP_ROLE) == "particles" and ob.get(PROP_DIR):
            try:
                update_particles(ob, scene.frame_current)
            except Exception as e:  # a bad frame must not break playback or rendering
                print(f"powder import: {ob.name}, frame {scene.frame_current}: {e}",
                      file=sys.stderr)


@persistent
def powder_load_post(*_args):
    """After a .blend loads, show each particles object's current frame again."""
    _shown.clear()
    if bpy.context.scene is not None:
        powder_frame_change(bpy.context.scene)


_atexit_set = False


def _same_handler(a, b):
    return getattr(a, "__name__", None) == b.__name__ and getattr(a, "__module__", None) == b.__module__


def install_handlers():
    """Add the handlers once (replacing any left by an earlier load of this file)."""
    global _atexit_set
    if not _atexit_set:
        # bpy as a Python module (4.5) deadlocks at process exit when an app handler is
        # still registered after a frame change; take ours off first. Harmless in Blender.
        atexit.register(remove_handlers)
        _atexit_set = True
    for lst, fn in ((bpy.app.handlers.frame_change_pre, powder_frame_change),
                    (bpy.app.handlers.load_post, powder_load_post)):
        for h in [h for h in lst if _same_handler(h, fn)]:
            lst.remove(h)
        lst.append(fn)


def remove_handlers():
    for lst, fn in ((bpy.app.handlers.frame_change_pre, powder_frame_change),
                    (bpy.app.handlers.load_post, powder_load_post)):
        for h in [h for h in lst if _same_handler(h, fn)]:
            lst.remove(h)


# ---------------------------------------------------------------------------------------
# Materials and nodes


def particles_material(name):
    """One material for every particle, two looks picked by the `kind` point attribute: a
    sand Principled BSDF for grains (kind 0) and a lighter, rougher one for dust (kind 1).
    (Point clouds in Blender 4.x take one material for all points, so the choice is made
    in the shader; edit the "Grain" and "Dust" nodes to restyle either.)"""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    out.location = (500, 0)
    kind = nodes.new("ShaderNodeAttribute")
    kind.name = kind.label = "kind"
    kind.attribute_type = "GEOMETRY"
    kind.attribute_name = "kind"
    kind.location = (-400, 250)
    looks = []
    for i, (label, color, rough) in enumerate((("Grain", GRAIN_COLOR, 0.9), ("Dust", DUST_COLOR, 1.0))):
        bsdf = nodes.new("ShaderNodeBsdfPrincipled")
        bsdf.name = bsdf.label = label
        bsdf.location = (-300, -100 - 400 * i)
        bsdf.inputs["Base Color"].default_value = (*_srgb_to_linear(color), 1.0)
        bsdf.inputs["Roughness"].default_value = rough
        looks.append(bsdf)
    mix = nodes.new("ShaderNodeMixShader")
    mix.location = (200, 0)
    links.new(kind.outputs["Fac"], mix.inputs["Fac"])  # 0 grain -> first, 1 dust -> second
    links.new(looks[0].outputs["BSDF"], mix.inputs[1])
    links.new(looks[1].outputs["BSDF"], mix.inputs[2])
    links.new(mix.outputs["Shader"], out.inputs["Surface"])
    mat.diffuse_color = (*_srgb_to_linear(GRAIN_COLOR), 1.0)  # the viewport's solid colour
    return mat


def smog_material(name, extinction):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    out.location = (300, 0)
    vol = nodes.new("ShaderNodeVolumePrincipled")
    vol.location = (0, 0)
    vol.inputs["Color"].default_value = (*_srgb_to_linear(SMOG_COLOR), 1.0)
    vol.inputs["Density"].default_value = extinction
    vol.inputs["Density Attribute"].default_value = "density"
    vol.inputs["Anisotropy"].default_value = 0.3
    links.new(vol.outputs["Volume"], out.inputs["Volume"])
    return mat


def _socket(items, name):
    for s in items:
        if s.name == name:
            return s
    raise KeyError(name)


def points_node_group(name, material):
    """Mesh vertices -> point cloud (radius: the `radius` attribute x Radius Scale), with
    the particles material; every point attribute carries over onto the points."""
    ng = bpy.data.node_groups.new(name, "GeometryNodeTree")
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    scale = ng.interface.new_socket("Radius Scale", in_out="INPUT", socket_type="NodeSocketFloat")
    scale.default_value = 1.0
    scale.min_value = 0.0
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = ng.nodes, ng.links

    gin = nodes.new("NodeGroupInput")
    gin.location = (-800, 0)
    gout = nodes.new("NodeGroupOutput")
    gout.location = (300, 0)

    radius = nodes.new("GeometryNodeInputNamedAttribute")
    radius.data_type = "FLOAT"
    radius.inputs["Name"].default_value = "radius"
    radius.location = (-800, -200)
    mul = nodes.new("ShaderNodeMath")
    mul.operation = "MULTIPLY"
    mul.location = (-550, -200)
    links.new(radius.outputs["Attribute"], mul.inputs[0])
    links.new(gin.outputs["Radius Scale"], mul.inputs[1])

    m2p = nodes.new("GeometryNodeMeshToPoints")
    m2p.mode = "VERTICES"
    m2p.location = (-300, 0)
    links.new(gin.outputs["Geometry"], m2p.inputs["Mesh"])
    links.new(mul.outputs["Value"], m2p.inputs["Radius"])

    setmat = nodes.new("GeometryNodeSetMaterial")
    setmat.location = (0, 0)
    setmat.inputs["Material"].default_value = material
    links.new(m2p.outputs["Points"], setmat.inputs["Geometry"])
    links.new(setmat.outputs["Geometry"], gout.inputs["Geometry"])
    return ng


# ---------------------------------------------------------------------------------------
# Smog


def make_smog(out_dir, name, collection, extinction):
    files = frame_files(os.path.join(out_dir, "smog"), "vdb")
    if not files:
        return None
    first, last = next(iter(files)), list(files)[-1]
    vol = bpy.data.volumes.new(f"{name}_smog")
    vol.filepath = files[first]
    vol.is_sequence = len(files) > 1
    # Scene frame f plays file (f - frame_start + 1 + frame_offset): file f at frame f.
    vol.frame_start = first
    vol.frame_duration = last - first + 1
    vol.frame_offset = first - 1
    vol.sequence_mode = "CLIP"  # no smog outside the run
    vol.display.density = extinction  # the viewport's, to match the render
    # Motion blur from the `velocity` grid (m/s) where the files have one (velocity_grid is
    # "velocity" by default; Blender refuses to set it before such a grid has loaded).
    vol.velocity_unit = "SECOND"
    vol.velocity_scale = 1.0
    vol.materials.append(smog_material(f"{name}_smog", extinction))
    ob = bpy.data.objects.new(f"{name}_smog", vol)
    ob.rotation_euler = ROTATION
    ob[PROP_DIR] = out_dir
    ob[PROP_ROLE] = "smog"
    collection.objects.link(ob)
    return ob


# ---------------------------------------------------------------------------------------
# Loading


def load(directory, *, smog=True, radius_scale=1.0, smog_extinction=EXTINCTION, set_scene=True,
         scene=None):
    """Import the powder output folder `directory` into `scene` (default: the current one).
    Returns {"collection", "particles", "smog" (None without VDB files), "frames", "fps"}."""
    out_dir = resolve_dir(directory)
    plys = frame_files(os.path.join(out_dir, "particles"), "ply")
    if not plys:
        raise FileNotFoundError(f"{out_dir}: no particles/NNNN.ply frames (is this a powder output folder?)")
    info = read_scene(out_dir)
    scene = scene or bpy.context.scene
    name = info["name"]
    first, last = next(iter(plys)), list(plys)[-1]

    coll = bpy.data.collections.new(f"powder {name}")
    scene.collection.children.link(coll)

    mesh = bpy.data.meshes.new(f"{name}_particles")
    ob = bpy.data.objects.new(f"{name}_particles", mesh)
    ob.rotation_euler = ROTATION
    ob[PROP_DIR] = out_dir
    ob[PROP_FIRST] = first
    ob[PROP_LAST] = last
    ob[PROP_ROLE] = "particles"
    coll.objects.link(ob)

    mat = particles_material(f"{name}_particles")
    mesh.materials.append(mat)
    mod = ob.modifiers.new("powder points", "NODES")
    mod.node_group = points_node_group(f"{name}_points", mat)
    mod[_socket(mod.node_group.interface.items_tree, "Radius Scale").identifier] = float(radius_scale)

    vol_ob = make_smog(out_dir, name, coll, float(smog_extinction)) if smog else None

    if set_scene:
        scene.frame_start = first
        scene.frame_end = last
        fps = info["fps"]
        scene.render.fps = max(1, round(fps))
        scene.render.fps_base = scene.render.fps / fps
        # The handler edits mesh data while frames change; rendering must not race it.
        scene.render.use_lock_interface = True

    install_handlers()
    frame = min(max(scene.frame_current, first), last) if set_scene else scene.frame_current
    update_particles(ob, frame, force=True)
    if set_scene and scene.frame_current != frame:
        scene.frame_set(frame)
    return {"collection": coll, "particles": ob, "smog": vol_ob,
            "frames": (first, last), "fps": info["fps"]}


# ---------------------------------------------------------------------------------------
# Add-on


class IMPORT_OT_powder(bpy.types.Operator):
    """Import a powder output folder: particles as an animated point cloud, smog as a volume"""

    bl_idname = "import_scene.powder"
    bl_label = "Import powder output"
    bl_options = {"REGISTER", "UNDO"}

    directory: bpy.props.StringProperty(name="Folder", subtype="DIR_PATH")
    filter_folder: bpy.props.BoolProperty(default=True, options={"HIDDEN"})
    smog: bpy.props.BoolProperty(name="Smog volume", default=True,
                                 description="Load smog/NNNN.vdb as a volume when present")
    radius_scale: bpy.props.FloatProperty(name="Radius scale", default=1.0, min=0.0,
                                          description="Rendered radius over the particle radius")
    smog_extinction: bpy.props.FloatProperty(
        name="Smog extinction", default=EXTINCTION, min=0.0,
        description="m^2/kg: the smog material's Density, per metre per kg/m^3 of smog")
    set_scene: bpy.props.BoolProperty(name="Set frame range and fps", default=True)

    def invoke(self, context, _event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        try:
            res = load(self.directory, smog=self.smog, radius_scale=self.radius_scale,
                       smog_extinction=self.smog_extinction, set_scene=self.set_scene,
                       scene=context.scene)
        except (OSError, ValueError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        first, last = res["frames"]
        self.report({"INFO"}, f"powder: frames {first}-{last} at {res['fps']:g} fps"
                              + (", with smog" if res["smog"] else ""))
        return {"FINISHED"}


def _menu(self, _context):
    self.layout.operator(IMPORT_OT_powder.bl_idname, text="powder output (folder)")


def register():
    bpy.utils.register_class(IMPORT_OT_powder)
    bpy.types.TOPBAR_MT_file_import.append(_menu)
    install_handlers()


def unregister():
    remove_handlers()
    bpy.types.TOPBAR_MT_file_import.remove(_menu)
    bpy.utils.unregister_class(IMPORT_OT_powder)


# ---------------------------------------------------------------------------------------
# Script: blender -b -P import_powder.py -- DIR [--save OUT.blend] [--no-smog] ...


def main(argv):
    import argparse

    p = argparse.ArgumentParser(prog="import_powder.py",
                                description="Import a powder output folder into Blender.")
    p.add_argument("dir", help="powder output folder (holds particles/ and scene.toml)")
    p.add_argument("--save", metavar="OUT.blend", help="save the .blend file here")
    p.add_argument("--no-smog", action="store_true", help="do not load the smog volume")
    p.add_argument("--radius-scale", type=float, default=1.0,
                   help="rendered radius over the particle radius (default 1)")
    p.add_argument("--extinction", type=float, default=EXTINCTION,
                   help=f"smog extinction in m^2/kg (default {EXTINCTION}, as powder render)")
    args = p.parse_args(argv)
    res = load(args.dir, smog=not args.no_smog, radius_scale=args.radius_scale,
               smog_extinction=args.extinction)
    first, last = res["frames"]
    print(f"powder import: {res['particles'].name}, frames {first}-{last} at {res['fps']:g} fps"
          + (f", smog {res['smog'].name}" if res["smog"] else ", no smog"))
    if args.save:
        bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(args.save))
        print(f"powder import: saved {os.path.abspath(args.save)}")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
