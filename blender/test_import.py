"""The Blender import, tested against real Blender: the `bpy` module from PyPI.

Runs the built `powder` binary (target/release/powder, or $POWDER_BIN) on a tiny scene with
grains and dust for 3 frames, imports the output with blender/import_powder.py in
background mode and checks what Blender makes of it: the objects, the frame range and fps,
the evaluated point cloud at frames 1 and 3 (and the mesh at 2) against the PLY files
(point counts, attributes, kinds, ids, radii, masses, positions and velocities in
Blender's z-up frame), the material's choice by kind, a small Cycles render (the points
show, grains and dust each in their own look and place), the smog volume (its grids per
frame, placement, material), a saved and reopened .blend, the add-on's operator, the
script's command line, and motion blur from the velocity attribute on a synthetic output.
Prints each check, then `blender: N passed, N failed`; exits 1 when any failed.

    python3 blender/test_import.py        (after `cargo build --release`)
"""

import math
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
BPY_PIN = "bpy==4.5.17"

try:
    import bpy
    import numpy as np
except ImportError as e:
    print(f"blender: FAILED: cannot import bpy ({e}). The Blender import test needs Blender as "
          f"a Python module for this Python ({sys.version.split()[0]}): "
          f"`python3 -m pip install {BPY_PIN}` (.ci/run does this).", file=sys.stderr)
    sys.exit(1)

sys.path.insert(0, HERE)
sys.dont_write_bytecode = True  # no blender/__pycache__ left in the work tree
import import_powder  # noqa: E402

# Grains thrown sideways into a falling cloud of dust: both kinds, a particle count that
# changes between frames (grains split into dust), and smog from frame 2.
SCENE = """\
name = "blender-test"
seed = 3

[domain]
resolution = [16, 16, 16]
cell_size = 0.02

[time]
fps = 24
frames = 3

[[body]]
kind = "grain"
shape = { type = "box", min = [0.04, 0.04, 0.04], max = [0.12, 0.12, 0.12] }
velocity = [3.0, 0.0, 1.0]

[[body]]
kind = "dust"
shape = { type = "sphere", center = [0.2, 0.2, 0.2], radius = 0.05 }
velocity = [-2.0, 1.0, 0.0]
"""

PLY_FIELDS = [("x", "float"), ("y", "float"), ("z", "float"), ("vx", "float"), ("vy", "float"),
              ("vz", "float"), ("mass", "float"), ("radius", "float"), ("kind", "uchar"),
              ("id", "uint")]

passed, failed = 0, 0


def check(name, ok, detail=""):
    global passed, failed
    if ok:
        passed += 1
        print(f"ok     {name}")
    else:
        failed += 1
        print(f"FAILED {name}" + (f": {detail}" if detail else ""))
    return ok


def read_ply(path):
    """powder's PLY, read independently of the importer: the header must be exactly
    DESIGN.md's, the body N records of 8 floats, a uchar and a uint."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    lines = data[:end].decode("ascii").splitlines()
    assert lines[0] == "ply" and lines[1] == "format binary_little_endian 1.0", lines[:2]
    lines = [l for l in lines if not l.startswith("comment")]
    n = int(lines[2].split()[2])
    assert lines[2].startswith("element vertex "), lines[2]
    props = [tuple(l.split()[1:][::-1]) for l in lines[3:-1]]
    assert props == PLY_FIELDS, props
    dtype = np.dtype([(k, {"float": "<f4", "uchar": "u1", "uint": "<u4"}[t]) for k, t in PLY_FIELDS])
    assert len(data) - end == n * dtype.itemsize, (len(data) - end, n * dtype.itemsize)
    return np.frombuffer(data, dtype=dtype, count=n, offset=end)


def evaluated_pointcloud(ob):
    """The point cloud that the particles object's Geometry Nodes make, evaluated now, with
    the geometry set that owns it (keep it referenced while reading the point cloud)."""
    dg = bpy.context.evaluated_depsgraph_get()
    ob_eval = ob.evaluated_get(dg)
    geom = ob_eval.evaluated_geometry()
    return ob_eval, geom, geom.pointcloud


def attr_array(attrs, name):
    a = attrs[name]
    n = len(a.data)
    if a.data_type == "FLOAT_VECTOR":
        buf = np.empty(n * 3, np.float32)
        a.data.foreach_get("vector", buf)
        return buf.reshape(n, 3)
    buf = np.empty(n, np.int32 if a.data_type == "INT" else np.float32)
    a.data.foreach_get("value", buf)
    return buf


def check_frame(ob, frame, ply, label):
    scene = bpy.context.scene
    scene.frame_set(frame)
    ob_eval, _geom, pc = evaluated_pointcloud(ob)
    if not check(f"{label}: the particles evaluate to a point cloud", pc is not None):
        return None
    n = len(ply)
    check(f"{label}: {n} points, as many as the PLY's vertices", len(pc.points) == n,
          f"{len(pc.points)} points")
    want = {"velocity": "FLOAT_VECTOR", "radius": "FLOAT", "mass": "FLOAT", "kind": "INT",
            "id": "INT"}
    have = {a.name: a.data_type for a in pc.attributes if a.domain == "POINT"}
    check(f"{label}: point attributes {sorted(want)} with their types",
          all(have.get(k) == t for k, t in want.items()), f"have {have}")
    if len(pc.points) != n or not all(have.get(k) == t for k, t in want.items()):
        return None
    a = {k: attr_array(pc.attributes, k) for k in list(want) + ["position"]}

    kinds = set(np.unique(a["kind"]).tolist())
    check(f"{label}: kind values {sorted(kinds)} are the PLY's", np.array_equal(a["kind"], ply["kind"]),
          f"PLY has {sorted(set(ply['kind'].tolist()))}")
    check(f"{label}: kind is only 0 (grain) or 1 (dust)", kinds <= {0, 1}, f"{sorted(kinds)}")
    check(f"{label}: ids are the PLY's", np.array_equal(a["id"], ply["id"].astype(np.int32)))
    check(f"{label}: radius and mass are the PLY's",
          np.allclose(a["radius"], ply["radius"], rtol=1e-6, atol=0)
          and np.allclose(a["mass"], ply["mass"], rtol=1e-6, atol=0))

    # World space: Blender z-up, (x, y, z) -> (x, -z, y), positions and velocities alike.
    m = np.array(ob_eval.matrix_world, dtype=np.float64)
    world = a["position"] @ m[:3, :3].T + m[:3, 3]
    want_world = np.stack([ply["x"], -ply["z"], ply["y"]], axis=1)
    err = float(np.max(np.abs(world - want_world))) if n else 0.0
    check(f"{label}: world positions are the PLY's (x, -z, y)", err < 1e-5, f"max error {err:g} m")
    vel_world = a["velocity"] @ m[:3, :3].T
    want_vel = np.stack([ply["vx"], -ply["vz"], ply["vy"]], axis=1)
    err = float(np.max(np.abs(vel_world - want_vel))) if n else 0.0
    check(f"{label}: world velocities are the PLY's (vx, -vz, vy)", err < 1e-5, f"max error {err:g} m/s")

    # One material on every point; its shader picks the grain or dust look by `kind`.
    mats = [m.name if m else None for m in pc.materials]
    check(f"{label}: the points carry the particles material", mats == ["blender-test_particles"], f"{mats}")
    return dict(zip(a["id"].tolist(), world))


class quiet_stdout:
    """Send file descriptor 1 (C code's prints too) to /dev/null for a while."""

    def __enter__(self):
        sys.stdout.flush()
        self.saved = os.dup(1)
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.close(null)

    def __exit__(self, *_):
        os.dup2(self.saved, 1)
        os.close(self.saved)


def luminance(c):
    return 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]


def check_material(mat):
    nt = mat.node_tree if mat and mat.use_nodes else None
    nodes = {n.name: n for n in nt.nodes} if nt else {}
    kind, grain, dust = nodes.get("kind"), nodes.get("Grain"), nodes.get("Dust")
    mix = next((n for n in nodes.values() if n.type == "MIX_SHADER"), None)
    ok = (kind is not None and kind.type == "ATTRIBUTE" and kind.attribute_name == "kind"
          and mix is not None and mix.inputs["Fac"].links
          and mix.inputs["Fac"].links[0].from_node == kind
          and mix.inputs[1].links and mix.inputs[1].links[0].from_node == grain
          and mix.inputs[2].links and mix.inputs[2].links[0].from_node == dust
          and any(l.to_socket.name == "Surface" for l in mix.outputs["Shader"].links))
    check("particles material: the `kind` attribute picks the Grain look (0) or the Dust look (1)", ok)
    if grain and dust:
        check("particles material: dust is lighter than sand",
              luminance(dust.inputs["Base Color"].default_value)
              > luminance(grain.inputs["Base Color"].default_value))


def check_render(ob, ply, frame):
    """Cycles renders the points, each kind in its own look: with grains red and dust blue,
    red pixels gather where the grains are and blue ones where the dust is."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    scene = bpy.context.scene
    scene.frame_set(frame)
    for o in scene.objects:
        if o.type == "VOLUME":
            o.hide_render = True
    nodes = ob.data.materials[0].node_tree.nodes
    nodes["Grain"].inputs["Base Color"].default_value = (1.0, 0.0, 0.0, 1.0)
    nodes["Dust"].inputs["Base Color"].default_value = (0.0, 0.0, 1.0, 1.0)
    cam = setup_camera(scene, 64)
    px = render(scene)
    h, w = px.shape[:2]
    seen = px[..., 3] > 0.5
    red = seen & (px[..., 0] > 2 * px[..., 2] + 0.02)
    blue = seen & (px[..., 2] > 2 * px[..., 0] + 0.02)
    check(f"Cycles renders the points (frame {frame}, 64x64: {int(seen.sum())} pixels covered, "
          f"{int(red.sum())} in the grain look, {int(blue.sum())} in the dust look)", seen.sum() >= 20)
    if not check("the render shows grains in the grain look and dust in the dust look",
                 red.sum() >= 5 and blue.sum() >= 5, f"{int(red.sum())} red, {int(blue.sum())} blue pixels"):
        return
    m = np.array(ob.matrix_world)
    def where(k):  # the image position (pixels) of the centroid of kind k
        sel = ply[ply["kind"] == k]
        c = np.array([sel["x"].mean(), sel["y"].mean(), sel["z"].mean(), 1.0])
        v = world_to_camera_view(scene, cam, Vector((m @ c)[:3]))
        return np.array([v.x * w, v.y * h])
    def centroid(mask):
        ys, xs = np.nonzero(mask)
        return np.array([xs.mean() + 0.5, ys.mean() + 0.5])
    g, d = where(0), where(1)
    r, b = centroid(red), centroid(blue)
    check("... red where the grains are, blue where the dust is",
          np.linalg.norm(r - g) < np.linalg.norm(r - d) and np.linalg.norm(b - d) < np.linalg.norm(b - g),
          f"grains at {g.round(1)}, dust at {d.round(1)}; red at {r.round(1)}, blue at {b.round(1)}")


def write_ply(path, arr):
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(arr)}\n"
              + "".join(f"property {t} {k}\n" for k, t in PLY_FIELDS) + "end_header\n")
    with open(path, "wb") as f:
        f.write(header.encode("ascii") + arr.tobytes())


def setup_camera(scene, size):
    """An orthographic camera 0.4 m across in front of the z-up domain, looking along +y,
    a sun shining the same way, and Cycles on the CPU at `size` x `size`, transparent."""
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    cam.data.type = "ORTHO"
    cam.data.ortho_scale = 0.4
    cam.location = (0.16, -1.0, 0.16)
    cam.rotation_euler = (math.pi / 2, 0.0, 0.0)
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy = 5.0
    sun.rotation_euler = (math.pi / 2, 0.0, 0.0)
    for o in (cam, sun):
        scene.collection.objects.link(o)
    scene.camera = cam
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 8
    scene.cycles.use_denoising = False
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    return cam


def render(scene):
    """Render the current frame; its pixels as an (h, w, 4) array, row 0 at the bottom."""
    folder = tempfile.mkdtemp(prefix="powder-render-")
    scene.render.filepath = os.path.join(folder, "frame.png")
    try:
        with quiet_stdout():  # Cycles prints a line per render stage
            bpy.ops.render.render(write_still=True)
        img = bpy.data.images.load(scene.render.filepath)
        w, h = img.size
        px = np.empty(w * h * 4, np.float32)
        img.pixels.foreach_get(px)
        bpy.data.images.remove(img)
        return px.reshape(h, w, 4)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def check_motion_blur(tmp):
    """Cycles blurs the points along their `velocity` attribute (m/s), even on a frame
    whose particle count differs from its neighbours'. A column of 1 cm spheres moving
    along +x at 6 m/s, rendered at 24 fps with a half-frame shutter, smears over
    6 * 0.5 / 24 = 0.125 m: 20 pixels at 0.4 m per 64 pixels."""
    out = os.path.join(tmp, "blur")
    os.makedirs(os.path.join(out, "particles"))
    with open(os.path.join(out, "scene.toml"), "w") as f:
        f.write('name = "blur"\n[time]\nfps = 24\n')
    dtype = np.dtype([(k, {"float": "<f4", "uchar": "u1", "uint": "<u4"}[t]) for k, t in PLY_FIELDS])
    for frame, n in ((1, 5), (2, 6), (3, 5)):
        a = np.zeros(n, dtype)
        a["x"], a["y"], a["z"] = 0.16, np.linspace(0.05, 0.27, n), 0.16
        a["vx"], a["radius"], a["mass"], a["id"] = 6.0, 0.01, 1e-3, np.arange(n)
        write_ply(os.path.join(out, "particles", f"{frame:04d}.ply"), a)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    import_powder.load(out)
    scene = bpy.context.scene
    setup_camera(scene, 64)
    scene.frame_set(2)
    extent = {}
    for blur in (False, True):
        scene.render.use_motion_blur = blur
        scene.render.motion_blur_shutter = 0.5
        cols = np.nonzero((render(scene)[..., 3] > 0.02).any(axis=0))[0]
        extent[blur] = int(cols.max() - cols.min() + 1) if len(cols) else 0
    streak = extent[True] - extent[False]
    check(f"motion blur: 6 m/s smears the points {streak} pixels along x (20 expected)",
          extent[False] > 0 and 12 <= streak <= 28, f"widths {extent}")


def check_volume(vol_ob, part_ob, vdbs):
    scene = bpy.context.scene
    check("smog: a VOLUME object", vol_ob is not None and vol_ob.type == "VOLUME")
    if vol_ob is None:
        return
    check("smog: the same placement as the particles (rotated +90 degrees about X)",
          all(abs(a - b) < 1e-9 for ra, rb in zip(vol_ob.matrix_world, part_ob.matrix_world)
              for a, b in zip(ra, rb))
          and abs(vol_ob.rotation_euler.x - math.pi / 2) < 1e-6)
    for frame in (1, len(vdbs)):
        scene.frame_set(frame)
        dg = bpy.context.evaluated_depsgraph_get()
        vol = vol_ob.evaluated_get(dg).data
        ok = vol.grids.load()
        names = [g.name for g in vol.grids]
        check(f"smog frame {frame}: grids load, with `density`", ok and "density" in names,
              f"loaded {ok}, grids {names}, error {vol.grids.error_message!r}")
        fp = bpy.path.abspath(vol.grids.frame_filepath)
        check(f"smog frame {frame}: plays {os.path.basename(vdbs[frame])}",
              os.path.samefile(fp, vdbs[frame]) if os.path.exists(fp) else False, f"plays {fp}")
    mat = vol_ob.data.materials[0] if vol_ob.data.materials else None
    pv = [n for n in mat.node_tree.nodes if n.type == "PRINCIPLED_VOLUME"] if mat else []
    check("smog: a Principled Volume material reading `density`",
          len(pv) == 1 and pv[0].inputs["Density Attribute"].default_value == "density"
          and any(l.to_socket.name == "Volume" for l in pv[0].outputs["Volume"].links))
    if pv:
        got = pv[0].inputs["Density"].default_value
        check("smog: Density is the extinction 66.7 m^2/kg of `powder render`", abs(got - 66.7) < 1e-4, f"{got}")
    check("smog: the velocity grid drives motion blur",
          "velocity" not in names or (vol_ob.data.velocity_grid == "velocity" and vol_ob.data.velocity_unit == "SECOND"),
          f"velocity_grid {vol_ob.data.velocity_grid!r}")


def main():
    binary = os.environ.get("POWDER_BIN") or os.path.join(ROOT, "target", "release", "powder")
    if not os.path.isfile(binary):
        check("the powder binary is built", False, f"{binary} missing: run `cargo build --release`")
        return
    print(f"blender: bpy {bpy.app.version_string}, powder {binary}")
    tmp = tempfile.mkdtemp(prefix="powder-blender-")
    try:
        run(binary, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run(binary, tmp):
    scene_path = os.path.join(tmp, "tiny.toml")
    with open(scene_path, "w") as f:
        f.write(SCENE)
    out = os.path.join(tmp, "out")
    p = subprocess.run([binary, "run", scene_path, "--out", out, "--frames", "3", "--quiet"],
                       capture_output=True, text=True, timeout=300)
    if not check("powder runs the tiny scene", p.returncode == 0, f"exit {p.returncode}: {p.stderr.strip()}"):
        return
    plys = {f: os.path.join(out, "particles", f"{f:04d}.ply") for f in (1, 2, 3)}
    if not check("powder wrote particles/0001-0003.ply", all(map(os.path.isfile, plys.values()))):
        return
    ply = {f: read_ply(p) for f, p in plys.items()}
    vdbs = {f: os.path.join(out, "smog", f"{f:04d}.vdb") for f in (1, 2, 3)}
    has_smog = all(map(os.path.isfile, vdbs.values()))
    with open(os.path.join(out, "scene.toml"), "rb") as f:
        resolved = tomllib.load(f)
    fps = float(resolved["time"]["fps"])
    kinds = set(np.concatenate([a["kind"] for a in ply.values()]).tolist())
    print(f"blender: output {[len(a) for a in ply.values()]} particles in frames 1-3, kinds "
          f"{sorted(kinds)}, fps {fps:g}, smog {'yes' if has_smog else 'no'}")
    check("the run has both grains and dust", kinds == {0, 1}, f"kinds {sorted(kinds)}")
    if not has_smog:
        print("blender: NOTE: the run wrote no smog/NNNN.vdb; the volume checks only check that no volume is made")

    # 1. The module: import_powder.load(DIR) into an empty scene.
    bpy.ops.wm.read_factory_settings(use_empty=True)
    res = import_powder.load(out)
    scene = bpy.context.scene
    objs = list(scene.objects)
    parts = [o for o in objs if o.get("powder_role") == "particles"]
    vols = [o for o in objs if o.type == "VOLUME"]
    check("one particles object (a MESH with the Geometry Nodes modifier)",
          len(parts) == 1 and parts[0].type == "MESH"
          and any(m.type == "NODES" and m.node_group for m in parts[0].modifiers),
          f"{[(o.name, o.type) for o in objs]}")
    check(f"{'one' if has_smog else 'no'} smog volume object", len(vols) == (1 if has_smog else 0),
          f"{[(o.name, o.type) for o in objs]}")
    check("nothing else in the scene", len(objs) == 1 + (1 if has_smog else 0), f"{[o.name for o in objs]}")
    check("frame range 1-3, the frames found", (scene.frame_start, scene.frame_end) == (1, 3),
          f"{scene.frame_start}-{scene.frame_end}")
    got_fps = scene.render.fps / scene.render.fps_base
    check(f"fps {fps:g} from scene.toml", abs(got_fps - fps) < 1e-6 and fps == 24, f"{got_fps}")
    if not parts:
        return
    ob = parts[0]
    check("the particles are rotated +90 degrees about X (y-up to z-up)",
          abs(ob.rotation_euler.x - math.pi / 2) < 1e-6 and ob.rotation_euler.y == 0 and ob.rotation_euler.z == 0)
    check("the frame_change_pre handler is installed",
          any(getattr(h, "__name__", "") == "powder_frame_change" for h in bpy.app.handlers.frame_change_pre))

    w1 = check_frame(ob, 1, ply[1], "frame 1")
    w3 = check_frame(ob, 3, ply[3], "frame 3")
    if w1 and w3:
        common = sorted(set(w1) & set(w3))
        moved = max((float(np.max(np.abs(w3[i] - w1[i]))) for i in common), default=0.0)
        check("changing frame 1 -> 3 moves the particles", len(common) > 0 and moved > 1e-3,
              f"{len(common)} common ids, largest move {moved:g} m")
    # The mesh itself carries the attributes too (the handler's work, before the modifier).
    scene.frame_set(2)
    mesh = ob.data
    check("frame 2: the mesh has one vertex per particle and the attributes",
          len(mesh.vertices) == len(ply[2])
          and all(k in mesh.attributes for k in ("velocity", "radius", "mass", "kind", "id")),
          f"{len(mesh.vertices)} vertices, attributes {[a.name for a in mesh.attributes]}")
    check("frames outside the run hold the nearest one",
          (scene.frame_set(10), len(ob.data.vertices))[1] == len(ply[3]))
    check_material(ob.data.materials[0] if ob.data.materials else None)
    if has_smog:
        check_volume(res["smog"], ob, vdbs)
    check_render(ob, ply[3], 3)

    # 2. Saved and reopened: the persistent handler still loads frames.
    blend = os.path.join(tmp, "saved.blend")
    pname = ob.name
    scene.frame_set(1)
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    bpy.ops.wm.open_mainfile(filepath=blend)
    ob = bpy.data.objects.get(pname)
    ok = ob is not None
    if ok:
        bpy.context.scene.frame_set(2)
        _, _geom, pc = evaluated_pointcloud(ob)
        ok = pc is not None and len(pc.points) == len(ply[2])
    check("a saved .blend reopens and still changes frames (frame 2)", ok)

    # 3. The add-on: register, File > Import's operator on the particles/ subfolder, unregister.
    bpy.ops.wm.read_factory_settings(use_empty=True)
    import_powder.register()
    try:
        r = bpy.ops.import_scene.powder(directory=os.path.join(out, "particles"), radius_scale=2.0)
        objs = list(bpy.context.scene.objects)
        ob = next((o for o in objs if o.get("powder_role") == "particles"), None)
        ok = r == {"FINISHED"} and ob is not None and len(objs) == 1 + (1 if has_smog else 0)
        if ok:
            bpy.context.scene.frame_set(3)
            _, _geom, pc = evaluated_pointcloud(ob)
            rad = attr_array(pc.attributes, "radius")
            ok = len(rad) == len(ply[3]) and np.allclose(rad, 2.0 * ply[3]["radius"], rtol=1e-6)
        check("the add-on's operator imports the folder (radius scale 2 doubles the radii)", ok,
              f"{r}, objects {[o.name for o in objs]}")
    finally:
        import_powder.unregister()
    check("unregister removes the handlers",
          not any(getattr(h, "__name__", "") == "powder_frame_change" for h in bpy.app.handlers.frame_change_pre))

    # 4. The script's command line (Blender-as-a-module runs it as `python3 import_powder.py`;
    #    the Blender binary as `blender -b -P import_powder.py -- DIR`).
    blend2 = os.path.join(tmp, "cli.blend")
    p = subprocess.run([sys.executable, os.path.join(HERE, "import_powder.py"), out, "--save", blend2],
                       capture_output=True, text=True, timeout=300)
    check("`import_powder.py DIR --save OUT.blend` imports and saves",
          p.returncode == 0 and os.path.isfile(blend2) and "frames 1-3" in p.stdout,
          f"exit {p.returncode}: {p.stdout.strip()[-500:]} {p.stderr.strip()[-500:]}")

    # 5. Motion blur from the velocity attribute, on a synthetic output.
    check_motion_blur(tmp)


if __name__ == "__main__":
    try:
        main()
    except Exception:
        import traceback

        traceback.print_exc()
        check("the test ran to the end", False, "an exception (above)")
    print(f"blender: {passed} passed, {failed} failed")
    sys.stdout.flush()
    sys.exit(1 if failed else 0)
