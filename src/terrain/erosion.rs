//! Landscape evolution: fluvial incision by the stream-power law with
//! hillslope diffusion, the model of Braun & Willett (2013) that fastscapelib
//! and Landlab's `FastscapeEroder` solve.
//!
//! One step of `dt` years:
//! 1. uplift: every interior cell rises by `uplift · dt` (the edge is a
//!    fixed base level);
//! 2. flow routing on the basin graph (steepest descent, each closed basin's
//!    pit drained through its lowest pass);
//! 3. incision, ∂h/∂t = −K A^m S^n, implicit along the flow graph, each
//!    receiver solved before its donors: exact for n = 1, Newton's method per
//!    cell otherwise. A cell at or below its receiver's new height is not
//!    incised: inside a closed basin cells wear down towards its pit, never
//!    below it, and the path from the pit back up to the pass is not cut, so
//!    a depression drains by its outlet cutting back into it;
//!    optionally, threshold-slope collapse along the same graph;
//! 4. diffusion, ∂h/∂t = D ∇²h, implicit by alternating directions, the edge
//!    fixed.
//!
//! Two flavours share the solver. [`erode`] (the `Erode` node) is
//! fastscapelib's model as its examples run it: heights kept in f64 over
//! the run, its router with its choices among equal slopes and passes
//! ([`route_basins_fastscape`]), no incision of a cell whose receiver stood
//! higher (a lake cell beside the spill), Peaceman–Rachford diffusion; it
//! agrees with fastscapelib to a fraction of a metre after 100 steps
//! (`tests/integration/richdem.rs`); with `deposition`, incision also lays down
//! sediment (Yuan et al. 2019), solved as fastscapelib-fortran solves it.
//! [`step`] is one step of the drainage stage of
//! SuperResolve and Cascade, on f32 heights with the faster router
//! ([`route_basins`]) and a first-order diffusion that cannot ring.
//!
//! The flow graph is a forest, one tree per outlet; incision, deposition
//! and collapse solve each tree on its own thread ([`Trees`]), in the
//! sequential order within it, so results do not depend on the thread
//! count. Routing is sequential but for the receivers.
//!
//! Written here rather than taken from a crate: no Rust crate implements the
//! implicit stream-power solver, and fastscapelib (C++, GPL-3) is compared
//! with, not linked.

use rayon::prelude::*;

use super::drainage::{
    Elevation, Routing, Trees, receiver_distance, route_basins, route_basins_fastscape,
};
use crate::error::{Error, Result};
use crate::heightfield::Heightfield;

/// Parameters of [`erode`], in physical units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamPower {
    /// Erodibility K, in m^(1−2m) / yr.
    pub k: f64,
    /// Drainage-area exponent m.
    pub m: f64,
    /// Slope exponent n.
    pub n: f64,
    /// Hillslope diffusivity D, m² / yr (0: none).
    pub diffusion: f64,
    /// Uplift rate, m / yr.
    pub uplift: f64,
    /// Time step, years.
    pub dt: f64,
    /// Number of steps.
    pub steps: usize,
    /// Sediment deposition G (dimensionless, ≥ 0; 0: none): the
    /// efficient-deposition term of Yuan et al. (2019), (G / A) times the
    /// sediment flux from upstream, for n = 1 ([`erode`] only).
    pub deposition: f64,
    /// Threshold slope S_c, m/m (0: none): after incision, slopes steeper
    /// than this along the flow collapse to it, the material removed
    /// (Landlab's `ThresholdEroder`; [`erode`] only).
    pub threshold_slope: f64,
}

impl Default for StreamPower {
    fn default() -> Self {
        StreamPower {
            k: 2e-5,
            m: 0.45,
            n: 1.0,
            diffusion: 0.0,
            uplift: 0.0,
            dt: 1000.0,
            steps: 10,
            deposition: 0.0,
            threshold_slope: 0.0,
        }
    }
}

impl StreamPower {
    /// Refuses parameters the solver cannot use.
    pub fn check(&self) -> Result<()> {
        let finite = [
            self.k,
            self.m,
            self.n,
            self.diffusion,
            self.uplift,
            self.dt,
            self.deposition,
            self.threshold_slope,
        ];
        if finite.iter().any(|v| !v.is_finite()) {
            return Err(Error::parameter("erosion parameters must be finite"));
        }
        if self.k < 0.0
            || self.diffusion < 0.0
            || self.dt <= 0.0
            || self.deposition < 0.0
            || self.threshold_slope < 0.0
        {
            return Err(Error::parameter(
                "erosion needs k, diffusion, deposition, threshold_slope ≥ 0 and dt > 0",
            ));
        }
        if !(0.0..=2.0).contains(&self.m) || !(0.5..=4.0).contains(&self.n) {
            return Err(Error::parameter("erosion needs 0 ≤ m ≤ 2 and 0.5 ≤ n ≤ 4"));
        }
        Ok(())
    }
}

/// One step of the drainage stage (see the module's documentation) on the
/// heights `d` of a `w`×`h` grid of `cell`-metre cells; returns the routing
/// it incised along.
pub fn step(d: &mut [f32], w: usize, h: usize, cell: f64, p: &StreamPower) -> Routing {
    uplift(d, w, h, p);
    let r = route_basins(d, w, h);
    if p.k > 0.0 {
        incise(d, w, cell, &r, &Trees::of(&r), None, None, p);
    }
    if p.diffusion > 0.0 {
        diffuse(d, w, h, p.diffusion * p.dt / (cell * cell));
    }
    r
}

/// One step of [`erode`]'s flavour on f64 heights, drainage areas weighted
/// by `rain` when given; returns the drainage area of each cell in m².
fn fastscape_step(
    d: &mut [f64],
    w: usize,
    h: usize,
    cell: f64,
    p: &StreamPower,
    rain: Option<&[f32]>,
) -> Vec<f64> {
    uplift(d, w, h, p);
    let r = route_basins_fastscape(d, w, h);
    let area = match rain {
        Some(rain) => weighted_areas(&r, rain, cell * cell),
        None => r.area.iter().map(|a| a * cell * cell).collect(),
    };
    let trees = Trees::of(&r);
    if p.deposition > 0.0 {
        incise_and_deposit(d, w, h, cell, &trees, &area, p);
    } else if p.k > 0.0 {
        let before = d.to_vec();
        incise(
            d,
            w,
            cell,
            &r,
            &trees,
            rain.map(|_| area.as_slice()),
            Some(&before),
            p,
        );
    }
    if p.threshold_slope > 0.0 {
        collapse(d, w, cell, &trees, p.threshold_slope);
    }
    if p.diffusion > 0.0 {
        diffuse_adi(d, w, h, p.diffusion * p.dt / (cell * cell));
    }
    area
}

/// Raises every interior cell by `uplift · dt`.
fn uplift<E: Elevation>(d: &mut [E], w: usize, h: usize, p: &StreamPower) {
    if p.uplift == 0.0 {
        return;
    }
    let u = p.uplift * p.dt;
    for y in 1..h.saturating_sub(1) {
        for v in &mut d[y * w + 1..(y + 1) * w - 1] {
            *v = E::from_f64(v.to_f64() + u);
        }
    }
}

/// Drainage area of each cell in m², every upstream cell (itself included)
/// counting its area times its precipitation; donors first along `r`'s
/// order.
fn weighted_areas(r: &Routing, rain: &[f32], cell_area: f64) -> Vec<f64> {
    let mut area: Vec<f64> = rain.iter().map(|&p| p as f64 * cell_area).collect();
    for &c in r.order.iter().rev() {
        let c = c as usize;
        let rc = r.receiver[c] as usize;
        if rc != c {
            area[rc] += area[c];
        }
    }
    area
}

/// Drainage areas, in cells, below which [`incise`] looks (A·cell²)^m up.
const POW_TABLE: usize = 4096;

/// The implicit stream-power update along `r`, receivers first, each tree
/// of `t` (`r`'s) on its own thread; drainage areas are `r`'s (in cells)
/// unless `weighted` gives them in m². With `before` (the heights before
/// the step), a cell whose receiver stood higher than itself is left as it
/// is, as fastscapelib leaves it.
#[allow(clippy::too_many_arguments)]
fn incise<E: Elevation>(
    d: &mut [E],
    w: usize,
    cell: f64,
    r: &Routing,
    t: &Trees,
    weighted: Option<&[f64]>,
    before: Option<&[E]>,
    p: &StreamPower,
) {
    let cell_area = cell * cell;
    // (A·cell²)^m for the small areas of most cells, each computed as the
    // loop would (areas are whole numbers of cells): powf was a third of
    // the step's time.
    let small: Vec<f64> = (0..POW_TABLE)
        .map(|a| (a as f64 * cell_area).powf(p.m))
        .collect();
    let area_m = |c: usize| match weighted {
        Some(a) => a[c].powf(p.m),
        None => {
            let a = r.area[c];
            match small.get(a as usize) {
                Some(v) if a == (a as usize) as f64 => *v,
                _ => (a * cell_area).powf(p.m),
            }
        }
    };
    let mut z = t.gather(d);
    t.split_mut(&mut z).into_par_iter().for_each(|(s, z)| {
        for k in 0..z.len() {
            let rk = t.receiver[s + k] as usize - s;
            if rk == k {
                continue;
            }
            let (c, rc) = (t.cells[s + k] as usize, t.cells[s + rk] as usize);
            if before.is_some_and(|b| b[rc].to_f64() > b[c].to_f64()) {
                continue;
            }
            let (hc, hr) = (z[k].to_f64(), z[rk].to_f64());
            let drop = hc - hr;
            if drop <= 0.0 {
                // In a lake: its outlet incises, not its floor.
                continue;
            }
            let len = receiver_distance(w, c, rc) * cell;
            // pow(x, 1) is x exactly: skipped for the linear law.
            let len_n = if p.n == 1.0 { len } else { len.powf(p.n) };
            let f = p.k * p.dt * area_m(c) / len_n;
            let new_drop = if p.n == 1.0 {
                drop / (1.0 + f)
            } else {
                solve_drop(drop, f, p.n)
            };
            z[k] = E::from_f64(hr + new_drop);
        }
    });
    t.scatter(&z, d);
}

/// Threshold-slope collapse (Landlab's `ThresholdEroder`): along the flow
/// graph, receivers first, each cell lowered to at most `slope` (m/m) above
/// its receiver, the material removed.
fn collapse(d: &mut [f64], w: usize, cell: f64, t: &Trees, slope: f64) {
    let mut z = t.gather(d);
    t.split_mut(&mut z).into_par_iter().for_each(|(s, z)| {
        for k in 0..z.len() {
            let rk = t.receiver[s + k] as usize - s;
            if rk != k {
                let len = receiver_distance(w, t.cells[s + k] as usize, t.cells[s + rk] as usize);
                z[k] = z[k].min(z[rk] + slope * len * cell);
            }
        }
    });
    t.scatter(&z, d);
}

/// Incision with sediment deposition (n = 1): the stream-power law plus
/// Yuan et al. (2019)'s term (G / A) · Qs, Qs the volume eroded upstream
/// per year, solved as fastscapelib-fortran's
/// `StreamPowerLawSingleFlowDirection` solves it: Gauss–Seidel sweeps along
/// the flow graph, each taking the sediment flux from the last, until the
/// heights move less than 10⁻⁴ of the highest plus 10⁻⁴ m in RMS (at most
/// 100 sweeps). Each tree of `t` is solved on its own, side by side, and
/// stops when its own heights settle (fastscapelib-fortran stops all at
/// once, on the RMS of the whole grid: on a 960² tile 10 steps with G = 1
/// ran 1.6 times faster on 2 threads, and landed nearer the 100-sweep
/// solution in RMS, 0.49 m against 0.65). A cell at or below
/// the water level of its receiver lies in a lake and is not incised; the
/// sediment reaching a lake's sill fills it, in proportion to each cell's
/// depth, up to the lake's volume, and the rest goes on downstream. `area`
/// is each cell's drainage area in m².
#[allow(clippy::too_many_arguments)]
fn incise_and_deposit(
    d: &mut [f64],
    w: usize,
    h: usize,
    cell: f64,
    t: &Trees,
    area: &[f64],
    p: &StreamPower,
) {
    let top = d.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let tol = 1e-4 * top + 1e-4;
    let before: &[f64] = d;
    let trees: Vec<Vec<f64>> = (0..t.start.len() - 1)
        .into_par_iter()
        .map(|i| deposit_tree(before, w, h, cell, t, i, area, p, tol))
        .collect();
    for (i, z) in trees.into_iter().enumerate() {
        for (k, v) in z.into_iter().enumerate() {
            d[t.cells[t.start[i] + k] as usize] = v;
        }
    }
}

/// [`incise_and_deposit`] on tree `i` of `t`; returns its new heights in
/// the tree's order.
#[allow(clippy::too_many_arguments)]
fn deposit_tree(
    d: &[f64],
    w: usize,
    h: usize,
    cell: f64,
    t: &Trees,
    i: usize,
    area: &[f64],
    p: &StreamPower,
    tol: f64,
) -> Vec<f64> {
    let (s, e) = (t.start[i], t.start[i + 1]);
    let n = e - s;
    let cells = &t.cells[s..e];
    let recv: Vec<usize> = t.receiver[s..e].iter().map(|&r| r as usize - s).collect();
    let cell_area = cell * cell;
    let ht: Vec<f64> = cells.iter().map(|&c| d[c as usize]).collect();
    let mut z = ht.clone();
    let mut hp = ht.clone();
    // The volume eroded upstream of each cell (itself excluded), in metres
    // of one cell.
    let mut upstream = vec![0.0f64; n];
    let mut water = vec![0.0f64; n];
    let mut sill: Vec<usize> = (0..n).collect();
    let mut volume = vec![0.0f64; n];
    let mut sediment = vec![0.0f64; n];
    for _ in 0..100 {
        for k in 0..n {
            let rk = recv[k];
            let c = cells[k] as usize;
            if rk == k {
                water[k] = ht[k];
                sill[k] = k;
                volume[k] = 0.0;
                continue;
            }
            let elev = if super::hydrology::is_edge(w, h, c) {
                ht[k]
            } else {
                ht[k] + upstream[k] * p.deposition * cell_area / area[c]
            };
            let wr = water[rk];
            if elev > wr {
                let len = receiver_distance(w, c, cells[rk] as usize) * cell;
                let f = p.k * p.dt * area[c].powf(p.m) / len;
                z[k] = ((elev + f * z[rk]) / (1.0 + f)).max(wr);
                sill[k] = k;
                volume[k] = 0.0;
            } else {
                z[k] = elev;
                sill[k] = sill[rk];
                volume[sill[k]] += wr - z[k];
            }
            water[k] = wr.max(z[k]);
        }
        let err = (z.iter().zip(&hp).map(|(a, b)| (a - b).powi(2)).sum::<f64>() / n as f64).sqrt();
        hp.copy_from_slice(&z);
        // The eroded volume, accumulated donors first; a lake's sill keeps
        // what fills the lake.
        let mut acc: Vec<f64> = ht.iter().zip(&hp).map(|(a, b)| a - b).collect();
        for k in (0..n).rev() {
            let rk = recv[k];
            if rk == k {
                sediment[k] = acc[k];
                continue;
            }
            let own = ht[k] - hp[k];
            let mut from_above = acc[k] - own;
            upstream[k] = from_above;
            if sill[k] == k {
                if from_above <= 0.0 {
                    sediment[k] = 0.0;
                } else {
                    sediment[k] = from_above.min(volume[k]);
                    from_above = (from_above - volume[k]).max(0.0);
                }
            }
            acc[k] = from_above + own;
            acc[rk] += acc[k];
        }
        if err <= tol {
            break;
        }
    }
    for k in 0..n {
        let sk = sill[k];
        if volume[sk] > 0.0 {
            z[k] += sediment[sk].clamp(0.0, volume[sk]) / volume[sk] * (water[k] - z[k]);
        }
    }
    z
}

/// The new drop x in (0, drop] with x − drop + f·xⁿ = 0: Newton's method
/// from x = drop, kept inside the bracket that shrinks around the root
/// (g(0) < 0 < g(drop) and g rises), bisecting where a Newton step would
/// leave it. For n > 1 Newton alone converges from the right; for n < 1
/// (g concave, infinitely steep at 0) it can overshoot, which the bracket
/// catches: so the solve converges for every f, however large dt is.
fn solve_drop(drop: f64, f: f64, n: f64) -> f64 {
    let (mut lo, mut hi) = (0.0f64, drop);
    let mut x = drop;
    for _ in 0..100 {
        let xn = x.powf(n);
        let g = x - drop + f * xn;
        if g > 0.0 {
            hi = x;
        } else {
            lo = x;
        }
        let dg = 1.0 + n * f * xn / x.max(f64::MIN_POSITIVE);
        let mut next = x - g / dg;
        if !(next > lo && next < hi) {
            next = 0.5 * (lo + hi);
        }
        if (next - x).abs() <= 1e-12 * drop.max(1.0) || hi - lo <= 1e-14 * drop.max(1.0) {
            return next;
        }
        x = next;
    }
    x
}

/// Implicit linear diffusion by alternating directions: half a step implicit
/// along rows, then half along columns (Peaceman–Rachford with the explicit
/// halves dropped, which stays stable for any step). `a` is D·dt / cell².
/// The edge stays fixed.
fn diffuse(d: &mut [f32], w: usize, h: usize, a: f64) {
    if w < 3 || h < 3 {
        return;
    }
    let half = a / 2.0;
    let solve_lines = |d: &mut [f32], transposed: bool| {
        let (len, lines) = if transposed { (h, w) } else { (w, h) };
        let out: Vec<Vec<f32>> = (1..lines - 1)
            .into_par_iter()
            .map(|l| {
                let at = |k: usize| if transposed { k * w + l } else { l * w + k };
                let rhs: Vec<f64> = (0..len).map(|k| d[at(k)] as f64).collect();
                thomas(&rhs, half).into_iter().map(|v| v as f32).collect()
            })
            .collect();
        for (l, line) in (1..lines - 1).zip(out) {
            for (k, v) in line.into_iter().enumerate().take(len - 1).skip(1) {
                let i = if transposed { k * w + l } else { l * w + k };
                d[i] = v;
            }
        }
    };
    solve_lines(d, false);
    solve_lines(d, true);
}

/// Peaceman–Rachford alternating-direction implicit diffusion, as
/// fastscapelib's `DiffusionADIEroder` solves it: half a step implicit along
/// rows and explicit along columns, then half a step the other way round.
/// `a` is D·dt / cell²; the edge stays fixed.
fn diffuse_adi(z: &mut [f64], w: usize, h: usize, a: f64) {
    if w < 3 || h < 3 {
        return;
    }
    let c = a / 2.0;
    // One half step: implicit along lines of `len` cells, explicit across
    // them; `at(line, k)` is the index of the k-th cell of a line.
    let half =
        |z: &mut [f64], len: usize, lines: usize, at: &(dyn Fn(usize, usize) -> usize + Sync)| {
            let src = &*z;
            let out: Vec<Vec<f64>> = (1..lines - 1)
                .into_par_iter()
                .map(|l| {
                    let rhs: Vec<f64> = (0..len)
                        .map(|k| {
                            let v = src[at(l, k)];
                            if k == 0 || k == len - 1 {
                                v
                            } else {
                                (1.0 - 2.0 * c) * v + c * (src[at(l - 1, k)] + src[at(l + 1, k)])
                            }
                        })
                        .collect();
                    thomas(&rhs, c)
                })
                .collect();
            for (l, line) in (1..lines - 1).zip(out) {
                for (k, v) in line.into_iter().enumerate() {
                    z[at(l, k)] = v;
                }
            }
        };
    half(z, w, h, &|y, x| y * w + x);
    half(z, h, w, &|x, y| y * w + x);
}

/// Solves (1 + 2a)·x_k − a·(x_{k−1} + x_{k+1}) = b_k for the interior of one
/// line, its two ends fixed at b's (the Thomas algorithm).
fn thomas(b: &[f64], a: f64) -> Vec<f64> {
    let n = b.len();
    let mut x = b.to_vec();
    if n < 3 {
        return x;
    }
    let diag = 1.0 + 2.0 * a;
    let mut c = vec![0.0; n];
    let mut r = vec![0.0; n];
    for k in 1..n - 1 {
        let mut rhs = b[k];
        if k == 1 {
            rhs += a * b[0];
        }
        if k == n - 2 {
            rhs += a * b[n - 1];
        }
        let (cp, rp) = if k == 1 {
            (0.0, 0.0)
        } else {
            (c[k - 1], r[k - 1])
        };
        let m = diag + a * cp;
        c[k] = -a / m;
        r[k] = (rhs + a * rp) / m;
    }
    x[n - 2] = r[n - 2];
    for k in (1..n - 2).rev() {
        x[k] = r[k] - c[k] * x[k + 1];
    }
    x
}

/// What [`erode`] returns beside the heights.
#[derive(Debug, Clone)]
pub struct Eroded {
    pub height: Heightfield,
    /// Drainage area of each cell in m² (weighted by precipitation when
    /// given), from the last step's routing.
    pub area_m2: Vec<f32>,
    /// Lowering of each cell over the run, in metres, uplift included
    /// (negative: raised: diffusion's deposits, or uplift outpacing erosion).
    pub erosion_m: Vec<f32>,
}

/// Runs `p.steps` steps of `p` on `hf` (square cells, no voids), drainage
/// areas weighted by `precipitation` (a grid of `hf`'s size, relative
/// rates ≥ 0) when given.
pub fn erode(
    hf: &Heightfield,
    p: &StreamPower,
    precipitation: Option<&Heightfield>,
) -> Result<Eroded> {
    p.check()?;
    if hf.void_count() > 0 {
        return Err(Error::parameter(
            "the input has voids; fill them first (FillVoids)",
        ));
    }
    let (w, h) = (hf.width(), hf.height());
    let rain = match precipitation {
        None => None,
        Some(r) => {
            if (r.width(), r.height()) != (w, h) {
                return Err(Error::parameter(format!(
                    "the precipitation is {}×{} cells, the input {w}×{h}",
                    r.width(),
                    r.height()
                )));
            }
            if let Some(i) = r.data().iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
                return Err(Error::parameter(format!(
                    "the precipitation must be a rate ≥ 0 in every cell; cell ({}, {}) is {}",
                    i % w,
                    i / w,
                    r.data()[i]
                )));
            }
            Some(r.data())
        }
    };
    let cell = hf.cell_size();
    let mut z: Vec<f64> = hf.data().iter().map(|&v| v as f64).collect();
    let mut area = vec![cell * cell; w * h];
    for _ in 0..p.steps {
        area = fastscape_step(&mut z, w, h, cell, p, rain);
    }
    let out = Heightfield::new(w, h, z.into_iter().map(|v| v as f32).collect(), cell)?
        .with_georef(hf.georef().cloned());
    if out.data().iter().any(|v| !v.is_finite()) {
        return Err(Error::parameter(
            "erosion made heights that are not finite numbers; lower dt or k",
        ));
    }
    let erosion_m = hf
        .data()
        .iter()
        .zip(out.data())
        .map(|(a, b)| a - b)
        .collect();
    Ok(Eroded {
        height: out,
        area_m2: area.into_iter().map(|a| a as f32).collect(),
        erosion_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(w: usize, h: usize, cell: f64, f: impl Fn(usize, usize) -> f32) -> Heightfield {
        let d = (0..w * h).map(|i| f(i % w, i / w)).collect();
        Heightfield::new(w, h, d, cell).unwrap()
    }

    #[test]
    fn one_cell_incises_as_the_exact_implicit_formula() {
        // A 3-cell-wide strip draining west: the middle cell's receiver is
        // the fixed edge cell at 0 m.
        let hf = plane(3, 3, 100.0, |x, _| if x == 0 { 0.0 } else { 10.0 });
        let p = StreamPower {
            k: 1e-4,
            m: 0.5,
            n: 1.0,
            dt: 100.0,
            steps: 1,
            ..StreamPower::default()
        };
        let e = erode(&hf, &p, None).unwrap();
        let f = 1e-4 * 100.0 * (100.0f64 * 100.0).sqrt() / 100.0;
        let want = 10.0 / (1.0 + f);
        assert!((e.height.get(1, 1) as f64 - want).abs() < 1e-4);
    }

    #[test]
    fn a_long_channel_incises_as_the_formula_below_and_above_the_table() {
        // One interior row draining west into the fixed edge, each cell
        // 1 m above the next: cell x drains itself and every interior cell
        // east of it (areas from 1 to past POW_TABLE), each solved after
        // its receiver.
        let w = POW_TABLE + 200;
        let (cell, m) = (90.0, 0.45);
        let hf = plane(w, 3, cell, |x, _| x as f32);
        let p = StreamPower {
            k: 2e-4,
            m,
            n: 1.0,
            dt: 1000.0,
            steps: 1,
            ..StreamPower::default()
        };
        let e = erode(&hf, &p, None).unwrap();
        let mut below = 0.0f64;
        for x in 1..w - 1 {
            let area = (w - 1 - x) as f64;
            let f = p.k * p.dt * (area * cell * cell).powf(m) / cell;
            // Erode keeps f64 heights over the run.
            let want = below + (x as f64 - below) / (1.0 + f);
            assert_eq!(e.height.get(x, 1), want as f32, "x = {x}, area {area}");
            below = want;
        }
    }

    #[test]
    fn newton_solves_the_nonlinear_law() {
        let hf = plane(3, 3, 100.0, |x, _| if x == 0 { 0.0 } else { 10.0 });
        let p = StreamPower {
            k: 1e-3,
            m: 0.5,
            n: 2.0,
            dt: 100.0,
            steps: 1,
            ..StreamPower::default()
        };
        let e = erode(&hf, &p, None).unwrap();
        let x = e.height.get(1, 1) as f64;
        // x = 10 − K dt A^m (x / L)^2
        let resid = x - 10.0 + 1e-3 * 100.0 * 100.0 * (x / 100.0).powi(2);
        assert!(resid.abs() < 1e-3, "{x} {resid}");
    }

    #[test]
    fn rivers_cut_through_a_dam_and_the_valley_drains() {
        // A valley sloping west with a 20 m dam across it at x = 20.
        let (w, h) = (40, 21);
        let hf = plane(w, h, 90.0, |x, y| {
            let valley = 2.0 * x as f32 + 3.0 * (y as f32 - 10.0).abs();
            valley + if x == 20 { 20.0 } else { 0.0 }
        });
        let before = super::super::drainage::drainage(&hf);
        let p = StreamPower {
            k: 5e-5,
            dt: 2000.0,
            steps: 20,
            ..StreamPower::default()
        };
        let e = erode(&hf, &p, None).unwrap();
        let after = super::super::drainage::drainage(&e.height);
        assert!(before.breaching_m3_per_km2 > 0.0);
        assert!(
            after.breaching_m3_per_km2 < 0.2 * before.breaching_m3_per_km2,
            "{before:?} {after:?}"
        );
        // The dam is cut where the river crosses it, deeper than anywhere on
        // the hillsides it spans.
        let cut = e.erosion_m[10 * w + 20];
        assert!(cut > 10.0, "{cut}");
        for y in (2..8).chain(13..19) {
            assert!(
                e.erosion_m[y * w + 20] < 0.5 * cut,
                "{y}: {:?}",
                e.erosion_m[y * w + 20]
            );
        }
    }

    #[test]
    fn diffusion_keeps_mass_away_from_the_edge_and_smooths() {
        let (w, h) = (31, 31);
        let hf = plane(
            w,
            h,
            10.0,
            |x, y| if x == 15 && y == 15 { 100.0 } else { 0.0 },
        );
        let p = StreamPower {
            k: 0.0,
            diffusion: 1.0,
            dt: 100.0,
            steps: 1,
            ..StreamPower::default()
        };
        let e = erode(&hf, &p, None).unwrap();
        let sum: f64 = e.height.data().iter().map(|v| *v as f64).sum();
        assert!((sum - 100.0).abs() < 0.5, "{sum}");
        assert!(e.height.get(15, 15) < 50.0 && e.height.get(16, 15) > 1.0);
    }

    #[test]
    fn deposition_fills_a_closed_basin_with_what_the_slopes_above_lose() {
        // A slope draining west into a closed basin, whose rim holds it.
        let (w, h) = (60, 40);
        let hf = plane(w, h, 90.0, |x, y| {
            let r = ((x as f32 - 20.0).powi(2) + (y as f32 - 20.0).powi(2)).sqrt();
            let basin = if r < 8.0 {
                -60.0 * (1.0 - r / 8.0)
            } else {
                0.0
            };
            let rim = if (8.0..11.0).contains(&r) { 200.0 } else { 0.0 };
            3.0 * x as f32 + basin + rim + ((x * 7 + y * 13) % 5) as f32 * 0.1
        });
        let p = StreamPower {
            k: 5e-5,
            diffusion: 0.1,
            dt: 1000.0,
            steps: 30,
            ..StreamPower::default()
        };
        let without = erode(&hf, &p, None).unwrap();
        let with = erode(
            &hf,
            &StreamPower {
                deposition: 1.0,
                ..p
            },
            None,
        )
        .unwrap();
        assert!(with.height.data().iter().all(|v| v.is_finite()));
        let raised: f64 = with
            .erosion_m
            .iter()
            .filter(|&&e| e < 0.0)
            .map(|&e| -e as f64)
            .sum();
        let lowered: f64 = with
            .erosion_m
            .iter()
            .filter(|&&e| e > 0.0)
            .map(|&e| e as f64)
            .sum();
        let raised_without: f64 = without
            .erosion_m
            .iter()
            .filter(|&&e| e < 0.0)
            .map(|&e| -e as f64)
            .sum();
        assert!(
            raised > 10.0 * raised_without.max(1.0),
            "{raised} {raised_without}"
        );
        assert!(
            raised < lowered,
            "deposits {raised} beyond erosion {lowered}"
        );
        // The basin's floor rose towards the rim's spill level (60 m below
        // the floor's surroundings); without deposition only diffusion
        // raises it.
        let floor = 20 * w + 20;
        assert!(with.erosion_m[floor] < -30.0, "{}", with.erosion_m[floor]);
        assert!(
            without.erosion_m[floor] > -10.0,
            "{}",
            without.erosion_m[floor]
        );
        let (a, b) = (
            super::super::drainage::drainage(&without.height).breaching_m3_per_km2,
            super::super::drainage::drainage(&with.height).breaching_m3_per_km2,
        );
        assert!(b <= a, "{b} {a}");
    }

    #[test]
    fn the_drop_is_solved_for_any_exponent_and_step() {
        // x − drop + f·xⁿ = 0 has one root in (0, drop); Newton alone
        // overshoots below 0 for n < 1 and large f.
        for n in [0.5, 0.7, 1.5, 2.0, 4.0] {
            for f in [1e-6, 1e-2, 1.0, 1e3, 1e9] {
                let drop = 37.0;
                let x = solve_drop(drop, f, n);
                assert!(x > 0.0 && x <= drop, "n {n} f {f}: {x}");
                // The root by plain bisection, to a nanometre.
                let (mut lo, mut hi) = (0.0f64, drop);
                for _ in 0..200 {
                    let mid = 0.5 * (lo + hi);
                    if mid - drop + f * mid.powf(n) > 0.0 {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
                assert!((x - lo).abs() <= 1e-9, "n {n} f {f}: {x}, root {lo}");
            }
        }
    }

    #[test]
    fn bad_parameters_are_refused() {
        let hf = plane(4, 4, 10.0, |_, _| 0.0);
        for p in [
            StreamPower {
                dt: 0.0,
                ..StreamPower::default()
            },
            StreamPower {
                k: f64::NAN,
                ..StreamPower::default()
            },
            StreamPower {
                n: 0.0,
                ..StreamPower::default()
            },
        ] {
            assert!(erode(&hf, &p, None).is_err());
        }
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        // Rough ground with pits, ridges and equal slopes.
        let hf = plane(96, 80, 90.0, |x, y| {
            let n = (x * 7919 + y * 104_729) % 1009;
            (x as f32 * 3.0 + (y as f32 * 0.2).sin() * 200.0 + n as f32 * 0.5).round()
        });
        let runs = [
            StreamPower {
                diffusion: 0.1,
                steps: 8,
                ..StreamPower::default()
            },
            StreamPower {
                deposition: 0.8,
                threshold_slope: 0.3,
                steps: 8,
                ..StreamPower::default()
            },
        ];
        for p in runs {
            let on = |threads: usize| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap()
                    .install(|| erode(&hf, &p, None).unwrap())
            };
            let (one, four) = (on(1), on(4));
            assert!(one.erosion_m.iter().any(|&e| e.abs() > 1.0), "{p:?}");
            let bits =
                |e: &Eroded| -> Vec<u32> { e.height.data().iter().map(|v| v.to_bits()).collect() };
            assert_eq!(bits(&one), bits(&four), "{p:?}");
            assert_eq!(one.area_m2, four.area_m2);
        }
    }

    #[test]
    fn collapse_leaves_no_slope_steeper_than_the_threshold_along_the_flow() {
        let hf = plane(40, 30, 30.0, |x, y| (x * x + y * 7) as f32 * 0.8);
        let p = StreamPower {
            k: 0.0,
            threshold_slope: 0.5,
            steps: 1,
            ..StreamPower::default()
        };
        let out = erode(&hf, &p, None).unwrap().height;
        let z: Vec<f64> = out.data().iter().map(|&v| v as f64).collect();
        let r = route_basins_fastscape(&z, 40, 30);
        let mut steep = 0;
        for (c, &rc) in r.receiver.iter().enumerate() {
            let rc = rc as usize;
            if rc != c {
                let s = (z[c] - z[rc]) / (receiver_distance(40, c, rc) * 30.0);
                assert!(s <= 0.5 + 1e-4, "cell {c}: slope {s}");
                steep += usize::from(s > 0.49);
            }
        }
        // The ground was steeper than 0.5 nearly everywhere east of x = 10.
        assert!(steep > 500, "{steep}");
    }
}
