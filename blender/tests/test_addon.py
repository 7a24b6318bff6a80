"""The add-on in a real Blender, in background mode:

    blender --background --factory-startup --python-exit-code 1 \\
        --python blender/tests/test_addon.py -- STYLEDEM_BIN WORK_DIR

It enables the add-on, builds a graph of the shipped Annapurna crop through
its operator (an Export to GeoTIFF, converted to a mesh, and one straight to
.glb), and checks each imported mesh's vertex count, extent in metres and
height range against the GeoTIFF that `styledem info --json` describes;
then lists the graph's parameters and sets one, which must land in the
graph file with its comments kept.
`tests/integration/blender.rs` runs it.
"""

import json
import os
import subprocess
import sys

import bpy

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "blender"))
import styledem_blender  # noqa: E402

exe, work = sys.argv[sys.argv.index("--") + 1 :][:2]
os.environ["STYLEDEM_BIN"] = exe
data = os.path.join(ROOT, "graphs", "data", "N28E083-annapurna.tif")
graph = os.path.join(work, "terrain.ron")
with open(graph, "w") as f:
    f.write(
        f"""Graph(
    format: 1,
    nodes: {{
        "tile":   Load(path: {json.dumps(data)}),
        "square": Resample(input: "tile", cell_size: 540.0),
        "dem":    Export(input: "square", path: "out/dem.tif", preview: "out/dem.png"),
        "mesh":   Export(input: "square", path: "out/mesh.glb"),
        // A weight for the parameter controls (a = b: the heights are square's).
        "mixed":  Lerp(a: "square", b: "square", alpha: 0.5),
        "both":   Export(input: "mixed", path: "out/mixed.tif"),
    }},
)
"""
    )

styledem_blender.register()
scene = bpy.context.scene
scene.styledem.graph = graph


def dem_info():
    """`styledem info --json` of the GeoTIFF the graph's `dem` node wrote."""
    r = subprocess.run(
        [exe, "info", "--json", os.path.join(work, "out", "dem.tif")],
        capture_output=True,
        text=True,
    )
    return json.loads(r.stdout)


failures = []
for node in ["dem", "mesh"]:
    scene.styledem.node = node
    scene.styledem.object_name = f"terrain-{node}"
    result = bpy.ops.styledem.build()
    if result != {"FINISHED"}:
        failures.append(f"{node}: the operator returned {result}: {scene.styledem.status}")
        continue
    info = dem_info()
    obj = bpy.data.objects[f"terrain-{node}"]
    verts = obj.data.vertices
    w, h = info["width"], info["height"]
    cell = info["cell_size_m"]
    xs = [v.co.x for v in verts]
    ys = [v.co.y for v in verts]
    zs = [v.co.z for v in verts]
    checks = [
        ("vertex count", len(verts), w * h, 0),
        ("east-west extent, m", max(xs) - min(xs), (w - 1) * cell, 0.5),
        ("north-south extent, m", max(ys) - min(ys), (h - 1) * cell, 0.5),
        ("lowest, m", min(zs), info["min_m"], 0.01),
        ("highest, m", max(zs), info["max_m"], 0.01),
    ]
    for what, got, want, tol in checks:
        if abs(got - want) > tol:
            failures.append(f"{node}: {what} {got} (want {want})")
    print(f"styledem add-on test: {node}: {len(verts)} vertices, "
          f"{max(xs) - min(xs):.1f} × {max(ys) - min(ys):.1f} m, {min(zs):.1f}–{max(zs):.1f} m")

# Building again replaces the object rather than adding one.
scene.styledem.node = "mesh"
scene.styledem.object_name = "terrain-mesh"
bpy.ops.styledem.build()
meshes = [o.name for o in bpy.data.objects if o.name.startswith("terrain-mesh")]
if meshes != ["terrain-mesh"]:
    failures.append(f"a rebuild added objects: {meshes}")

# The parameter controls list the graph's weight and write a change into it.
if bpy.ops.styledem.load_params() != {"FINISHED"}:
    failures.append(f"load_params: {scene.styledem.status}")
params = {(p.node, p.field): p for p in scene.styledem.params}
if set(params) != {("mixed", "alpha")}:
    failures.append(f"parameters listed: {sorted(params)}")
else:
    params[("mixed", "alpha")].float_value = 0.25
    text = open(graph).read()
    if "Lerp(a: \"square\", b: \"square\", alpha: 0.25)" not in text or "// A weight" not in text:
        failures.append(f"the graph after setting alpha: {text}")
    if bpy.ops.styledem.build() != {"FINISHED"}:
        failures.append(f"build after the change: {scene.styledem.status}")

# Following watch: a change to the graph re-imports the mesh. (The panel's
# operator is modal and runs on a timer, which background mode has not, so
# the test drives the same message handling the timer calls.)
import time  # noqa: E402

scene.styledem.node = "mesh"
scene.styledem.object_name = "terrain-mesh"
watcher = styledem_blender.Watcher(exe, graph)
pending = []


def wait_rebuild(what):
    global pending
    before = scene.styledem.status
    deadline = time.time() + 120
    while time.time() < deadline:
        pending = styledem_blender.follow(bpy.context, watcher, pending)
        if scene.styledem.status != before and scene.styledem.status.startswith("rebuilt"):
            return True
        time.sleep(0.1)
    failures.append(f"no rebuild {what}: {scene.styledem.status}")
    return False


scene.styledem.status = "waiting"
try:
    if wait_rebuild("at start"):
        n0 = len(bpy.data.objects["terrain-mesh"].data.vertices)
        styledem_blender.set_param(exe, graph, "square", "cell_size", "1080.0")
        scene.styledem.status = "waiting"
        if wait_rebuild("after the change"):
            n1 = len(bpy.data.objects["terrain-mesh"].data.vertices)
            # Cells twice as large: about a quarter of the vertices.
            if not 0.2 < n1 / n0 < 0.3:
                failures.append(f"followed rebuild: {n0} → {n1} vertices")
            print(f"styledem add-on test: following watch: {n0} → {n1} vertices")
finally:
    watcher.stop()

styledem_blender.unregister()
if failures:
    print("styledem add-on test FAILED:\n" + "\n".join(failures))
    sys.exit(1)
print("styledem add-on test passed")
