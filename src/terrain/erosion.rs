//! Landscape evolution: fluvial incision by the stream-power law with
//! hillslope diffusion, the model of Braun & Willett (2013) that fastscapelib
//! and Landlab's `FastscapeEroder` solve.
//!
//! One step of `dt` years:
//! 1. uplift: every interior cell rises by `uplift · dt` (the edge is a
//!    fixed base level);
//! 2. flow routing on the basin graph ([`route_basins`]: steepest descent,
//!    each closed basin's pit drained through its lowest pass), as
//!    fastscapelib routes;
//! 3. incision, ∂h/∂t = −K A^m S^n, implicit along the flow graph, each
//!    receiver solved before its donors: exact for n = 1, Newton's method per
//!    cell otherwise. A cell at or below its receiver's new height is not
//!    incised: inside a closed basin cells wear down towards its pit, never
//!    below it, and the path from the pit back up to the pass is not cut, so
//!    a depression drains by its outlet cutting back into it;
//! 4. diffusion, ∂h/∂t = D ∇²h, implicit (alternating-direction, two
//!    tridiagonal half steps), the edge fixed.
//!
//! Written here rather than taken from a crate: no Rust crate implements the
//! implicit stream-power solver, and fastscapelib (C++, GPL-3) is only
//! compared with, not ported.

use rayon::prelude::*;

use super::drainage::{Routing, receiver_distance, route_basins};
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
        }
    }
}

impl StreamPower {
    /// Refuses parameters the solver cannot use.
    pub fn check(&self) -> Result<()> {
        let finite = [self.k, self.m, self.n, self.diffusion, self.uplift, self.dt];
        if finite.iter().any(|v| !v.is_finite()) {
            return Err(Error::parameter("erosion parameters must be finite"));
        }
        if self.k < 0.0 || self.diffusion < 0.0 || self.dt <= 0.0 {
            return Err(Error::parameter(
                "erosion needs k ≥ 0, diffusion ≥ 0 and dt > 0",
            ));
        }
        if !(0.0..=2.0).contains(&self.m) || !(0.5..=4.0).contains(&self.n) {
            return Err(Error::parameter("erosion needs 0 ≤ m ≤ 2 and 0.5 ≤ n ≤ 4"));
        }
        Ok(())
    }
}

/// One step of `p` on the heights `d` of a `w`×`h` grid of `cell`-metre
/// cells; returns the routing it incised along.
pub fn step(d: &mut [f32], w: usize, h: usize, cell: f64, p: &StreamPower) -> Routing {
    if p.uplift != 0.0 {
        let u = (p.uplift * p.dt) as f32;
        for y in 1..h.saturating_sub(1) {
            for v in &mut d[y * w + 1..(y + 1) * w - 1] {
                *v += u;
            }
        }
    }
    let r = route_basins(d, w, h);
    if p.k > 0.0 {
        incise(d, w, cell, &r, p);
    }
    if p.diffusion > 0.0 {
        diffuse(d, w, h, p.diffusion * p.dt / (cell * cell));
    }
    r
}

/// Drainage areas, in cells, below which [`incise`] looks (A·cell²)^m up.
const POW_TABLE: usize = 4096;

/// The implicit stream-power update along `r`, receivers first.
fn incise(d: &mut [f32], w: usize, cell: f64, r: &Routing, p: &StreamPower) {
    let cell_area = cell * cell;
    // (A·cell²)^m for the small areas of most cells, each computed as the
    // loop would (areas are whole numbers of cells): powf was a third of
    // the step's time.
    let small: Vec<f64> = (0..POW_TABLE)
        .map(|a| (a as f64 * cell_area).powf(p.m))
        .collect();
    let area_m = |a: f64| match small.get(a as usize) {
        Some(v) if a == (a as usize) as f64 => *v,
        _ => (a * cell_area).powf(p.m),
    };
    for &c in &r.order {
        let c = c as usize;
        let rc = r.receiver[c] as usize;
        if rc == c {
            continue;
        }
        let (hc, hr) = (d[c] as f64, d[rc] as f64);
        let drop = hc - hr;
        if drop <= 0.0 {
            // In a lake: its outlet incises, not its floor.
            continue;
        }
        let len = receiver_distance(w, c, rc) * cell;
        // pow(x, 1) is x exactly: skipped for the linear law.
        let len_n = if p.n == 1.0 { len } else { len.powf(p.n) };
        let f = p.k * p.dt * area_m(r.area[c]) / len_n;
        let new_drop = if p.n == 1.0 {
            drop / (1.0 + f)
        } else {
            // g(x) = x − drop + f·x^n = 0 for the new drop x, from x = drop.
            let mut x = drop;
            for _ in 0..20 {
                let g = x - drop + f * x.powf(p.n);
                let dg = 1.0 + p.n * f * x.powf(p.n - 1.0);
                let next = (x - g / dg).max(0.0);
                if (next - x).abs() <= 1e-9 * drop.max(1.0) {
                    x = next;
                    break;
                }
                x = next;
            }
            x
        };
        d[c] = (hr + new_drop) as f32;
    }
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
    /// Drainage area of each cell in m², from the last step's routing.
    pub area_m2: Vec<f32>,
    /// Lowering of each cell over the run, in metres (negative: raised).
    pub erosion_m: Vec<f32>,
}

/// Runs `p.steps` steps of `p` on `hf` (square cells, no voids).
pub fn erode(hf: &Heightfield, p: &StreamPower) -> Result<Eroded> {
    p.check()?;
    if hf.void_count() > 0 {
        return Err(Error::parameter(
            "the input has voids; fill them first (FillVoids)",
        ));
    }
    let (w, h) = (hf.width(), hf.height());
    let mut out = hf.clone();
    let cell = hf.cell_size();
    let mut area = vec![cell * cell; w * h];
    for _ in 0..p.steps {
        let r = step(out.data_mut(), w, h, cell, p);
        area = r.area.iter().map(|a| a * cell * cell).collect();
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
        let e = erode(&hf, &p).unwrap();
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
        let e = erode(&hf, &p).unwrap();
        let mut below = 0.0f64;
        for x in 1..w - 1 {
            let area = (w - 1 - x) as f64;
            let f = p.k * p.dt * (area * cell * cell).powf(m) / cell;
            let want = (below + (x as f64 - below) / (1.0 + f)) as f32;
            assert_eq!(e.height.get(x, 1), want, "x = {x}, area {area}");
            below = want as f64;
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
        let e = erode(&hf, &p).unwrap();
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
        let e = erode(&hf, &p).unwrap();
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
        let e = erode(&hf, &p).unwrap();
        let sum: f64 = e.height.data().iter().map(|v| *v as f64).sum();
        assert!((sum - 100.0).abs() < 0.5, "{sum}");
        assert!(e.height.get(15, 15) < 50.0 && e.height.get(16, 15) > 1.0);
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
            assert!(erode(&hf, &p).is_err());
        }
    }
}
