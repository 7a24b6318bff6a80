#!/usr/bin/env python3
"""Runs Landlab's components on a grid for the tests that compare styledem's
Erode with them: ThresholdEroder after D8 steepest-descent routing
(FlowAccumulator with FlowDirectorD8; `--threshold-slope`), every edge node a fixed base
level (open boundary).

Input and output grids are raw little-endian float32, row-major, north row
first (Landlab's node order is south row first: flipped on the way in and
out). Prints one JSON line: {"seconds": wall time of the steps}."""
import argparse, json, time

import numpy as np
from landlab import RasterModelGrid
from landlab.components import FlowAccumulator, ThresholdEroder

p = argparse.ArgumentParser()
p.add_argument("--input", required=True)
p.add_argument("--output", required=True)
p.add_argument("--width", type=int, required=True)
p.add_argument("--height", type=int, required=True)
p.add_argument("--cell", type=float, required=True)
p.add_argument("--threshold-slope", type=float, required=True)
p.add_argument("--steps", type=int, required=True)
a = p.parse_args()

shape = (a.height, a.width)
z0 = np.fromfile(a.input, dtype="<f4").astype(np.float64).reshape(shape)[::-1]
grid = RasterModelGrid(shape, xy_spacing=a.cell)
grid.set_closed_boundaries_at_grid_edges(False, False, False, False)
z = grid.add_field("topographic__elevation", z0.ravel().copy(), at="node")
router = FlowAccumulator(grid, flow_director="FlowDirectorD8")
threshold = ThresholdEroder(grid, slope_crit=a.threshold_slope)

t = time.perf_counter()
for _ in range(a.steps):
    router.run_one_step()
    threshold.run_one_step()
seconds = time.perf_counter() - t
z.reshape(shape)[::-1].astype("<f4").tofile(a.output)
print(json.dumps({"seconds": seconds}))
