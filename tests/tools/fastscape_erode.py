#!/usr/bin/env python3
"""Runs fastscapelib's stream-power + hillslope-diffusion model on a grid, as
its documentation's examples do (SingleFlowRouter + MSTSinkResolver, carving;
SPLEroder; DiffusionADIEroder; every edge node a fixed base level), for the
tests and the benchmark that compare styledem's Erode with it.

Input and output grids are raw little-endian float32, row-major, north row
first. Prints one JSON line: {"seconds": wall time of the steps}."""
import argparse, json, time

import fastscapelib as fs
import numpy as np

p = argparse.ArgumentParser()
p.add_argument("--input", required=True)
p.add_argument("--output", required=True)
p.add_argument("--width", type=int, required=True)
p.add_argument("--height", type=int, required=True)
p.add_argument("--cell", type=float, required=True)
p.add_argument("--k", type=float, required=True)
p.add_argument("--m", type=float, required=True)
p.add_argument("--n", type=float, required=True)
p.add_argument("--diffusion", type=float, default=0.0)
p.add_argument("--uplift", type=float, default=0.0)
p.add_argument("--dt", type=float, required=True)
p.add_argument("--steps", type=int, required=True)
p.add_argument("--precipitation", help="raw float32 grid: relative precipitation")
p.add_argument("--tolerance", type=float, default=1e-6)
a = p.parse_args()

shape = (a.height, a.width)
z = np.fromfile(a.input, dtype="<f4").astype(np.float64).reshape(shape)
grid = fs.RasterGrid(list(shape), [a.cell, a.cell], fs.NodeStatus.FIXED_VALUE)
flow = fs.FlowGraph(grid, [fs.SingleFlowRouter(), fs.MSTSinkResolver()])
spl = fs.SPLEroder(flow, k_coef=a.k, area_exp=a.m, slope_exp=a.n, tolerance=a.tolerance)
diffusion = fs.DiffusionADIEroder(grid, a.diffusion) if a.diffusion > 0 else None
uplift = np.full(shape, a.uplift)
uplift[[0, -1], :] = 0.0
uplift[:, [0, -1]] = 0.0
source = 1.0
if a.precipitation:
    source = np.fromfile(a.precipitation, dtype="<f4").astype(np.float64).reshape(shape)
area = np.empty_like(z)

t = time.perf_counter()
for _ in range(a.steps):
    up = z + a.dt * uplift
    flow.update_routes(up)
    flow.accumulate(area, source)
    e = spl.erode(up, area, a.dt)
    z = up - e
    if diffusion is not None:
        z = z - diffusion.erode(z, a.dt)
seconds = time.perf_counter() - t
z.astype("<f4").tofile(a.output)
print(json.dumps({"seconds": seconds}))
