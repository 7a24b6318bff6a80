"""styledem for Blender: build a terrain graph and import its result as a mesh.

A panel in the 3D view's sidebar (N → styledem) picks a graph file and one of
its Export nodes. "Build and import" runs `styledem build GRAPH
--message-format json`, takes the files that node wrote, and imports the
heightfield as a mesh at true scale (metres; the graph's Export may write any
heightfield format: one that is not a glTF mesh is converted with `styledem
convert … .glb` first). "Follow watch" runs `styledem watch` on the graph and
re-imports the mesh each time a rebuild finishes, so editing and saving the
graph updates the scene. The mesh replaces the object of the same name,
keeping its transform. "Load parameters" lists the graph's seeds, levels
and mixing weights; changing one writes it into the graph file with
`styledem set` (keeping the file's comments), which a followed watch then
rebuilds.

The add-on only starts the `styledem` binary (the add-on preferences say
where it is) and reads its JSON messages; the graph file stays the source of
truth.
"""

import json
import os
import queue
import subprocess
import tempfile
import threading

import bpy

bl_info = {
    "name": "styledem",
    "author": "styledem",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "View3D > Sidebar > styledem",
    "description": "Build styledem terrain graphs and import their results as meshes",
    "category": "Import-Export",
}


def binary(context):
    prefs = context.preferences.addons.get(__name__)
    path = prefs.preferences.binary if prefs else ""
    return path or os.environ.get("STYLEDEM_BIN") or "styledem"


def messages(lines):
    """The JSON messages among `lines` (other output is skipped)."""
    out = []
    for line in lines:
        line = line.strip()
        if line.startswith("{"):
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                pass
    return out


def graph_nodes(exe, graph):
    """The graph's nodes in build order (`styledem graph --json`)."""
    r = subprocess.run([exe, "graph", graph, "--json"], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(r.stderr.strip() or f"styledem graph {graph} failed")
    return json.loads(r.stdout)["nodes"]


def export_nodes(exe, graph):
    """The ids of the graph's Export nodes."""
    return [n["id"] for n in graph_nodes(exe, graph) if n["kind"] == "Export"]


# The parameters that get a control: field → (integer, min, max), as on the
# live page of `styledem watch --serve`.
PARAMS = {
    "seed": (True, 0, 9999),
    "noise_seed": (True, 0, 9999),
    "level": (True, 0, 13),
    "alpha": (False, 0.0, 1.0),
    "truncation": (False, 0.0, 1.5),
    "drainage": (False, 0.0, 2.0),
}


def graph_params(exe, graph):
    """(node, field, value or None, integer) for each parameter with a control."""
    out = []
    for n in graph_nodes(exe, graph):
        p = n.get("params") or {}
        for field, (integer, _, _) in PARAMS.items():
            if field not in p:
                continue
            # `level` matters only with a style to mix in.
            if field == "level" and p.get("style") is None:
                continue
            out.append((n["id"], field, p[field], integer))
    return out


def ron_number(v, integer):
    """A number as RON text (floats keep a decimal point)."""
    if integer:
        return str(int(v))
    t = f"{v:.6g}"
    return t if any(c in t for c in ".en") else t + ".0"


def set_param(exe, graph, node, field, text):
    """`styledem set GRAPH NODE.FIELD VALUE`; raises with its error."""
    r = subprocess.run([exe, "set", graph, f"{node}.{field}", text], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(r.stderr.strip() or f"styledem set {node}.{field} failed")


def build(exe, graph):
    """Builds `graph`; returns its messages. Raises with the located error."""
    r = subprocess.run(
        [exe, "build", graph, "--message-format", "json"], capture_output=True, text=True
    )
    msgs = messages(r.stdout.splitlines())
    end = [m for m in msgs if m.get("reason") == "build-finished"]
    if r.returncode != 0 or not end or not end[-1].get("success"):
        raise RuntimeError(failure(end[-1] if end else None, r.stderr))
    return msgs


def failure(msg, stderr=""):
    if msg and "line" in msg:
        return f"{msg['file']}:{msg['line']}:{msg['column']}: {msg['message']}"
    if msg:
        return msg.get("message", "build failed")
    return stderr.strip().splitlines()[-1] if stderr.strip() else "build failed"


def mesh_file(exe, msgs, node):
    """The .glb of `node`'s output among `msgs` (converted when it is not one)."""
    paths = [
        m["path"]
        for m in msgs
        if m.get("reason") == "output" and m.get("node") == node
        and not m["path"].lower().endswith((".png", ".json"))
    ]
    if not paths:
        raise RuntimeError(f"the build wrote no heightfield for Export node {node!r}")
    path = paths[0]
    if path.lower().endswith(".glb"):
        return path
    out = os.path.join(tempfile.mkdtemp(prefix="styledem-"), f"{node}.glb")
    r = subprocess.run([exe, "convert", path, out], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(r.stderr.strip() or f"styledem convert {path} failed")
    return out


def numpy_bool_shim():
    """Blender 3.4's glTF importer uses `numpy.bool`, which NumPy 1.24
    removed; Debian 12 packages that Blender with a newer NumPy. Restore the
    alias (the builtin `bool`, as it always was) where it is missing."""
    import numpy

    if "bool" not in numpy.__dict__:
        numpy.bool = bool


def import_mesh(context, path, name):
    """Imports the glTF mesh at `path` as the object `name`, replacing one of
    that name (and keeping its transform)."""
    old = bpy.data.objects.get(name)
    matrix = old.matrix_world.copy() if old else None
    before = set(bpy.data.objects)
    numpy_bool_shim()
    bpy.ops.import_scene.gltf(filepath=path)
    new = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    if not new:
        raise RuntimeError(f"{path}: no mesh was imported")
    obj = new[0]
    if old is not None:
        mesh = old.data
        bpy.data.objects.remove(old, do_unlink=True)
        if mesh.users == 0:
            bpy.data.meshes.remove(mesh)
    obj.name = name
    if matrix is not None:
        obj.matrix_world = matrix
    return obj


def build_and_import(context):
    s = context.scene.styledem
    exe = binary(context)
    graph = bpy.path.abspath(s.graph)
    node = s.node or (export_nodes(exe, graph) or [""])[0]
    msgs = build(exe, graph)
    obj = import_mesh(context, mesh_file(exe, msgs, node), s.object_name or node)
    end = [m for m in msgs if m.get("reason") == "build-finished"][-1]
    s.status = f"built: {end['computed']} computed, {end['cached']} cached"
    return obj


class STYLEDEM_OT_build(bpy.types.Operator):
    """Build the graph with styledem and import the Export node's result"""

    bl_idname = "styledem.build"
    bl_label = "Build and import"

    def execute(self, context):
        try:
            build_and_import(context)
        except (RuntimeError, OSError) as e:
            context.scene.styledem.status = str(e)
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        return {"FINISHED"}


class Watcher:
    """`styledem watch` as a subprocess, its JSON messages on a queue."""

    def __init__(self, exe, graph):
        self.proc = subprocess.Popen(
            [exe, "watch", graph, "--message-format", "json"],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        self.queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            for m in messages([line]):
                self.queue.put(m)

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def follow(context, watcher, pending):
    """Takes the watcher's new messages; at each finished rebuild, imports the
    Export node's result again. Returns the messages of the rebuild under way."""
    s = context.scene.styledem
    while True:
        try:
            m = watcher.queue.get_nowait()
        except queue.Empty:
            return pending
        pending.append(m)
        if m.get("reason") != "build-finished":
            continue
        msgs, pending = pending, []
        if not m.get("success"):
            s.status = failure(m)
            continue
        try:
            exe = binary(context)
            node = s.node or (export_nodes(exe, bpy.path.abspath(s.graph)) or [""])[0]
            import_mesh(context, mesh_file(exe, msgs, node), s.object_name or node)
            s.status = f"rebuilt: {m['computed']} computed, {m['cached']} cached"
        except (RuntimeError, OSError) as e:
            s.status = str(e)


class STYLEDEM_OT_watch(bpy.types.Operator):
    """Follow `styledem watch`: re-import the mesh whenever the graph rebuilds"""

    bl_idname = "styledem.watch"
    bl_label = "Follow watch"

    _timer = None
    _watcher = None
    _msgs = None

    def modal(self, context, event):
        s = context.scene.styledem
        if not s.watching:
            return self.finish(context)
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        self._msgs = follow(context, self._watcher, self._msgs)
        if self._watcher.proc.poll() is not None:
            s.status = "styledem watch stopped"
            return self.finish(context)
        return {"PASS_THROUGH"}

    def finish(self, context):
        context.window_manager.event_timer_remove(self._timer)
        self._watcher.stop()
        context.scene.styledem.watching = False
        return {"CANCELLED"}

    def execute(self, context):
        s = context.scene.styledem
        s.watching = True
        self._watcher = Watcher(binary(context), bpy.path.abspath(s.graph))
        self._msgs = []
        self._timer = context.window_manager.event_timer_add(0.2, window=context.window)
        context.window_manager.modal_handler_add(self)
        s.status = "watching"
        return {"RUNNING_MODAL"}


class STYLEDEM_OT_stop(bpy.types.Operator):
    """Stop following `styledem watch`"""

    bl_idname = "styledem.stop"
    bl_label = "Stop"

    def execute(self, context):
        context.scene.styledem.watching = False
        return {"FINISHED"}


_loading = False


def _param_changed(item, context):
    if _loading:
        return
    s = context.scene.styledem
    value = item.int_value if item.integer else item.float_value
    try:
        set_param(binary(context), bpy.path.abspath(s.graph), item.node, item.field,
                  ron_number(value, item.integer))
        s.status = f"set {item.node}.{item.field} = {ron_number(value, item.integer)}"
    except RuntimeError as e:
        s.status = str(e).splitlines()[0]


class StyledemParam(bpy.types.PropertyGroup):
    node: bpy.props.StringProperty()
    field: bpy.props.StringProperty()
    integer: bpy.props.BoolProperty()
    int_value: bpy.props.IntProperty(name="Value", min=0, max=9999, update=_param_changed)
    float_value: bpy.props.FloatProperty(name="Value", min=0.0, max=2.0, update=_param_changed)


class STYLEDEM_OT_load_params(bpy.types.Operator):
    """List the graph's seeds, levels and weights; changing one writes it into the graph"""

    bl_idname = "styledem.load_params"
    bl_label = "Load parameters"

    def execute(self, context):
        global _loading
        s = context.scene.styledem
        try:
            found = graph_params(binary(context), bpy.path.abspath(s.graph))
        except (RuntimeError, OSError, ValueError) as e:
            s.status = str(e).splitlines()[0]
            self.report({"ERROR"}, s.status)
            return {"CANCELLED"}
        _loading = True
        try:
            s.params.clear()
            for node, field, value, integer in found:
                item = s.params.add()
                item.node, item.field, item.integer = node, field, integer
                default = 0 if value is None else value
                if integer:
                    item.int_value = int(default)
                else:
                    item.float_value = float(1.0 if value is None else value)
        finally:
            _loading = False
        s.status = f"{len(found)} parameters"
        return {"FINISHED"}


class StyledemSettings(bpy.types.PropertyGroup):
    graph: bpy.props.StringProperty(name="Graph", subtype="FILE_PATH")
    node: bpy.props.StringProperty(
        name="Export node", description="The Export node to import (default: the first)"
    )
    object_name: bpy.props.StringProperty(
        name="Object", description="The object to create or replace (default: the node's id)"
    )
    status: bpy.props.StringProperty(name="Status")
    watching: bpy.props.BoolProperty(default=False)
    params: bpy.props.CollectionProperty(type=StyledemParam)


class StyledemPreferences(bpy.types.AddonPreferences):
    bl_idname = __name__
    binary: bpy.props.StringProperty(
        name="styledem binary",
        subtype="FILE_PATH",
        description="Path to the styledem executable (default: STYLEDEM_BIN, then PATH)",
    )

    def draw(self, context):
        self.layout.prop(self, "binary")


class STYLEDEM_PT_panel(bpy.types.Panel):
    bl_label = "styledem"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "styledem"

    def draw(self, context):
        s = context.scene.styledem
        col = self.layout.column()
        col.prop(s, "graph")
        col.prop(s, "node")
        col.prop(s, "object_name")
        col.operator(STYLEDEM_OT_build.bl_idname)
        if s.watching:
            col.operator(STYLEDEM_OT_stop.bl_idname)
        else:
            col.operator(STYLEDEM_OT_watch.bl_idname)
        col.operator(STYLEDEM_OT_load_params.bl_idname)
        for item in s.params:
            col.prop(item, "int_value" if item.integer else "float_value",
                     text=f"{item.node}.{item.field}")
        if s.status:
            col.label(text=s.status)


CLASSES = (
    StyledemParam,
    STYLEDEM_OT_load_params,
    StyledemSettings,
    StyledemPreferences,
    STYLEDEM_OT_build,
    STYLEDEM_OT_watch,
    STYLEDEM_OT_stop,
    STYLEDEM_PT_panel,
)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Scene.styledem = bpy.props.PointerProperty(type=StyledemSettings)


def unregister():
    del bpy.types.Scene.styledem
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
