//! `Erode(input, k, m, n, diffusion, uplift, dt, steps, deposition,
//! threshold_slope, precipitation, output)`: landscape evolution by the
//! stream-power law with hillslope diffusion ([`crate::terrain::erosion`],
//! the model fastscapelib solves, and with its schemes: implicit incision
//! along the flow graph, depressions routed through their passes on the
//! basin graph, Peaceman–Rachford diffusion), optional deposition and
//! threshold-slope collapse, over `steps` steps of `dt` years, the grid's
//! edge a fixed base level. Takes a heightfield with square cells and no voids (and, as
//! `precipitation`, an optional heightfield of the same size holding
//! relative rain rates ≥ 0); returns, by `output`, the eroded heights, the
//! drainage area (m²), or the depth eroded or deposited over the run (m).
//!
//! A whole-field node: erosion is not local (a river's incision depends on
//! all the area upstream), so it does not work patch by patch.

use std::sync::{Arc, Mutex, OnceLock};

use serde::{Deserialize, Serialize};

use super::{HF, Input, Kind, RunContext, Value, input};
use crate::error::{Error, Result};
use crate::graph::node::FieldError;
use crate::heightfield::Heightfield;
use crate::terrain::erosion::{self, StreamPower};

/// Landscape evolution (stream-power incision and hillslope diffusion) over
/// `steps` steps of `dt` years.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Erode {
    pub input: String,
    /// Relative precipitation rates (a heightfield of the input's size).
    #[serde(default)]
    pub precipitation: Option<String>,
    #[serde(default = "default_k")]
    pub k: f64,
    #[serde(default = "default_m")]
    pub m: f64,
    #[serde(default = "default_n")]
    pub n: f64,
    #[serde(default = "default_diffusion")]
    pub diffusion: f64,
    #[serde(default)]
    pub uplift: f64,
    #[serde(default = "default_dt")]
    pub dt: f64,
    #[serde(default = "default_steps")]
    pub steps: usize,
    /// Sediment deposition G (Yuan et al. 2019; 0: none).
    #[serde(default)]
    pub deposition: f64,
    /// Threshold slope for thermal collapse, m/m (0: none).
    #[serde(default)]
    pub threshold_slope: f64,
    #[serde(default)]
    pub output: Layer,
}

impl Erode {
    /// The solver's parameters.
    fn params(&self) -> StreamPower {
        StreamPower {
            k: self.k,
            m: self.m,
            n: self.n,
            diffusion: self.diffusion,
            uplift: self.uplift,
            dt: self.dt,
            steps: self.steps,
            deposition: self.deposition,
            threshold_slope: self.threshold_slope,
        }
    }
}

impl Kind for Erode {
    /// 2: `threshold_slope`; deposition's sweeps stop tree by tree (each
    /// tree of the flow graph until its own heights settle).
    const VERSION: u32 = 2;

    fn inputs(&self) -> Vec<Input<'_>> {
        let mut v = vec![input("input", &self.input, HF)];
        if let Some(p) = &self.precipitation {
            v.push(input("precipitation", p, HF));
        }
        v
    }

    fn check(&self) -> std::result::Result<(), FieldError> {
        check(&self.params())
    }

    fn run(&self, _: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        run(
            inputs[0],
            inputs.get(1).copied(),
            &self.params(),
            self.output,
        )
    }
}

/// Erodibility K, m^(1−2m)/yr: with m = 0.45, rivers draining 100 km² cut
/// about 1 mm/yr on a 1 % slope.
pub fn default_k() -> f64 {
    2e-5
}
pub fn default_m() -> f64 {
    0.45
}
pub fn default_n() -> f64 {
    1.0
}
/// Hillslope diffusivity, m²/yr: over the default 50,000 years at 90 m it
/// keeps the curvature of eroded terrain at real terrain's (0.05 leaves
/// one-cell notches: curvature p99 1.75 × real in `eval-sr --erode-steps
/// 50`; 0.1 gives 1.19, 0.15 0.91, 0.25 0.61, 1.0 0.18).
pub fn default_diffusion() -> f64 {
    0.1
}
pub fn default_dt() -> f64 {
    1000.0
}
pub fn default_steps() -> usize {
    50
}

/// The stream-power model of an Erode node with its defaults and `steps`.
pub fn default_stream_power(steps: usize) -> StreamPower {
    StreamPower {
        k: default_k(),
        m: default_m(),
        n: default_n(),
        diffusion: default_diffusion(),
        uplift: 0.0,
        dt: default_dt(),
        steps,
        deposition: 0.0,
        threshold_slope: 0.0,
    }
}

/// Which layer an Erode node returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Layer {
    /// The eroded heights, m.
    #[default]
    Height,
    /// Drainage area of the last step's flow routing, m² (weighted by the
    /// precipitation when given).
    DrainageArea,
    /// Depth removed over the run (incision and diffusion, uplift
    /// discounted), m; 0 where the ground rose.
    Erosion,
    /// Depth added over the run (diffusion's and, with `deposition`, the
    /// rivers' deposits), m; 0 elsewhere.
    Deposition,
}

/// Refuses what the solver cannot use; returns the field at fault.
pub fn check(p: &StreamPower) -> std::result::Result<(), FieldError> {
    let fields = [
        ("k", p.k),
        ("m", p.m),
        ("n", p.n),
        ("diffusion", p.diffusion),
        ("uplift", p.uplift),
        ("dt", p.dt),
        ("deposition", p.deposition),
        ("threshold_slope", p.threshold_slope),
    ];
    if let Some((f, v)) = fields.iter().find(|(_, v)| !v.is_finite()) {
        return Err((f, format!("{f} must be a finite number, not {v}")));
    }
    if p.k < 0.0 {
        return Err(("k", format!("k must be ≥ 0 (m^(1−2m)/yr), not {}", p.k)));
    }
    if p.diffusion < 0.0 {
        return Err((
            "diffusion",
            format!("diffusion must be ≥ 0 (m²/yr), not {}", p.diffusion),
        ));
    }
    if p.deposition < 0.0 {
        return Err((
            "deposition",
            format!("deposition must be ≥ 0, not {}", p.deposition),
        ));
    }
    if p.threshold_slope < 0.0 {
        return Err((
            "threshold_slope",
            format!(
                "threshold_slope must be ≥ 0 (m/m; 0: none), not {}",
                p.threshold_slope
            ),
        ));
    }
    if p.deposition > 0.0 && p.n != 1.0 {
        return Err((
            "deposition",
            format!(
                "deposition is solved for n = 1 only (Yuan et al. 2019's scheme), not n = {}",
                p.n
            ),
        ));
    }
    if p.dt <= 0.0 {
        return Err(("dt", format!("dt must be > 0 years, not {}", p.dt)));
    }
    if !(0.0..=2.0).contains(&p.m) {
        return Err(("m", format!("m must be between 0 and 2, not {}", p.m)));
    }
    if !(0.5..=4.0).contains(&p.n) {
        return Err(("n", format!("n must be between 0.5 and 4, not {}", p.n)));
    }
    if p.steps == 0 || p.steps > MAX_STEPS {
        return Err((
            "steps",
            format!("steps must be 1 to {MAX_STEPS}, not {}", p.steps),
        ));
    }
    Ok(())
}

/// More steps than this is a typo, not a terrain (a million steps of a
/// 1024² grid would run for days).
pub const MAX_STEPS: usize = 100_000;

fn run(
    input: &Value,
    precipitation: Option<&Value>,
    params: &StreamPower,
    output: Layer,
) -> Result<Value> {
    let hf = super::heightfield(input)?;
    let (ew, ns) = hf.ground_cell_size();
    // Within 1 %: a grid resampled to square cells keeps its geographic
    // georeferencing, square at its centre latitude to a column.
    if (ew - ns).abs() > 1e-2 * ns {
        return Err(Error::input(
            "input",
            format!(
                "erosion needs square cells; the input's are {ew:.1} × {ns:.1} m (Resample it with cell_size first)"
            ),
        ));
    }
    let rain = precipitation.map(super::heightfield).transpose()?;
    if let Some(r) = rain {
        if (r.width(), r.height()) != (hf.width(), hf.height()) {
            return Err(Error::input(
                "precipitation",
                format!(
                    "the precipitation is {}×{} cells, the input {}×{}",
                    r.width(),
                    r.height(),
                    hf.width(),
                    hf.height()
                ),
            ));
        }
        if let Some(i) = r.data().iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(Error::input(
                "precipitation",
                format!(
                    "the precipitation must be a rate ≥ 0 in every cell; cell ({}, {}) is {}{}",
                    i % r.width(),
                    i / r.width(),
                    r.data()[i],
                    if r.data()[i].is_nan() {
                        " (a void)"
                    } else {
                        ""
                    }
                ),
            ));
        }
    }
    let e = shared_run(hf, rain, params)?;
    let layer = |values: Vec<f32>| -> Result<Value> {
        let out = Heightfield::new(hf.width(), hf.height(), values, hf.cell_size())?
            .with_georef(hf.georef().cloned());
        Ok(Value::Heightfield(out))
    };
    // The uplift the interior received, to tell erosion from the net change.
    let (w, h) = (hf.width(), hf.height());
    let uplifted = |i: usize| {
        if crate::terrain::hydrology::is_edge(w, h, i) {
            0.0
        } else {
            (params.uplift * params.dt * params.steps as f64) as f32
        }
    };
    match output {
        Layer::Height => Ok(Value::Heightfield(e.height.clone())),
        Layer::DrainageArea => layer(e.area_m2.clone()),
        Layer::Erosion => layer(
            e.erosion_m
                .iter()
                .enumerate()
                .map(|(i, v)| (v + uplifted(i)).max(0.0))
                .collect(),
        ),
        Layer::Deposition => layer(
            e.erosion_m
                .iter()
                .enumerate()
                .map(|(i, v)| (-(v + uplifted(i))).max(0.0))
                .collect(),
        ),
    }
}

/// One erosion run per input, precipitation and parameters in a process:
/// a graph that exports several layers of a run (`Height`, `DrainageArea`,
/// …, each an Erode node of its own, run side by side) computes it once;
/// the others wait for it. The last [`RUNS_KEPT`] runs are kept.
fn shared_run(
    hf: &Heightfield,
    rain: Option<&Heightfield>,
    params: &StreamPower,
) -> Result<Arc<erosion::Eroded>> {
    type Slot = Arc<OnceLock<std::result::Result<Arc<erosion::Eroded>, String>>>;
    static RUNS: Mutex<Vec<(blake3::Hash, Slot)>> = Mutex::new(Vec::new());
    let mut h = blake3::Hasher::new();
    h.update(b"styledem-erode-run");
    for grid in std::iter::once(hf).chain(rain) {
        h.update(&(grid.width() as u64).to_le_bytes());
        h.update(&(grid.height() as u64).to_le_bytes());
        h.update(&grid.cell_size().to_le_bytes());
        h.update(bytemuck::cast_slice(grid.data()));
    }
    let p = params;
    for v in [
        p.k,
        p.m,
        p.n,
        p.diffusion,
        p.uplift,
        p.dt,
        p.steps as f64,
        p.deposition,
        p.threshold_slope,
    ] {
        h.update(&v.to_le_bytes());
    }
    let key = h.finalize();
    let slot: Slot = {
        let mut runs = RUNS.lock().unwrap_or_else(|e| e.into_inner());
        match runs.iter().find(|(k, _)| *k == key) {
            Some((_, s)) => s.clone(),
            None => {
                let s: Slot = Arc::default();
                runs.push((key, s.clone()));
                if runs.len() > RUNS_KEPT {
                    runs.remove(0);
                }
                s
            }
        }
    };
    slot.get_or_init(|| {
        erosion::erode(hf, params, rain)
            .map(Arc::new)
            .map_err(|e| e.to_string())
    })
    .clone()
    .map_err(Error::Parameter)
}

/// Erosion runs kept for the other layers of the same run.
const RUNS_KEPT: usize = 2;
