//! The reports as their commands print them: tables and summary lines, by
//! `Display`.

use std::fmt;

use super::{EvalReport, SetStats, SrReport};

impl fmt::Display for EvalReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = self;
        writeln!(
            f,
            "{} ({}², {} m cells) against {} real patches from {} tiles",
            r.model,
            r.resolution,
            r.cell_size_m,
            r.real.patches,
            r.reference_tiles.len()
        )?;
        writeln!(
            f,
            "{:<10} {:>8} {:>16} {:>8} {:>14} {:>12} {:>10} {:>9} {:>10} {:>10}",
            "set",
            "patches",
            "breach m³/km²",
            "ratio",
            "fill m³/km²",
            "slope mean°",
            "slope EMD°",
            "spectrum",
            "curv EMD",
            "curv p99"
        )?;
        let row = |f: &mut fmt::Formatter<'_>, name: &str, s: &SetStats, ratio: Option<f64>| {
            writeln!(
                f,
                "{:<10} {:>8} {:>16.0} {:>8} {:>14.0} {:>12.2} {:>10.2} {:>9.2} {:>10.2} {:>10.2}",
                name,
                s.patches,
                s.breach_volume_m3_per_km2,
                ratio.map_or("-".into(), |v| format!("{v:.2}")),
                s.fill_volume_m3_per_km2,
                s.slope_mean_deg,
                s.slope_emd_deg,
                s.spectrum_slope,
                s.curvature_emd_per_km,
                s.curvature_p99_per_km
            )
        };
        row(f, "real", &r.real, None)?;
        row(f, "generated", &r.generated, Some(r.breach_ratio_generated))?;
        if let Some(e) = &r.encoded {
            row(f, "encoded", e, r.breach_ratio_encoded)?;
        }
        if let (Some(v), Some(raw)) = (r.encoder_rmse_of_relief, r.encoder_rmse_of_relief_raw) {
            let how = match r.encoder_refine_steps {
                0 => String::new(),
                n => format!(", refined with {n} steps ({})", r.encoder_refine_objective),
            };
            writeln!(
                f,
                "encoder reconstruction RMSE{how}: {:.2} % of relief after retargeting ({:.2} % before)",
                100.0 * v,
                100.0 * raw
            )?;
        }
        Ok(())
    }
}

impl fmt::Display for SrReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = self;
        writeln!(
            f,
            "{} ({}): {}× reduction to {} m, rebuilt at {} m with drainage {}, against bicubic \
             and without the drainage stage",
            r.model,
            r.pipeline,
            r.factor,
            r.cell_size_m * r.factor as f64,
            r.cell_size_m,
            r.drainage
        )?;
        writeln!(
            f,
            "{:<12} {:>6} {:>18} {:>22} {:>8} {:>24} {:>16} {:>16} {:>10}",
            "tile",
            "cells",
            "slope EMD° SR/bic",
            "breaching ×real SR/un/bic",
            "real τ",
            "τ SR/un/bic",
            "seam ×ctl SR/un",
            "seam ×off SR/re",
            "curv p99 ×"
        )?;
        for t in &r.tiles {
            writeln!(
                f,
                "{:<12} {:>6} {:>9.2} {:>8.2} {:>7.2} {:>7.2} {:>6.2} {:>8.2} {:>7.2} {:>7.2} {:>7.2} {:>8.2} {:>7.2} {:>8.2} {:>7.2} {:>10.2}",
                t.tile,
                t.cells,
                t.super_resolved.slope_emd_deg,
                t.bicubic.slope_emd_deg,
                t.super_resolved.breaching_ratio,
                t.undrained.breaching_ratio,
                t.bicubic.breaching_ratio,
                t.real_drainage.area_exponent,
                t.super_resolved.drainage.area_exponent,
                t.undrained.drainage.area_exponent,
                t.bicubic.drainage.area_exponent,
                t.seam_contrast_p99,
                t.undrained_seam_contrast_p99,
                t.seam_gradient_p99_ratio,
                t.real_seam_gradient_p99_ratio,
                t.super_resolved.curvature_p99_per_km / t.real_curvature_p99_per_km.max(1e-9)
            )?;
        }
        let n = r.tiles.len();
        let eroded = r.erode.as_ref().map(|e| {
            (
                format!("eroded ({} steps of {} years)", e.steps, e.dt),
                "the real terrain eroded the same (breaching ×its own)".to_string(),
                e,
            )
        });
        let mut rows = vec![
            ("with the drainage stage".to_string(), &r.super_resolved),
            ("without it".to_string(), &r.undrained),
            ("bicubic".to_string(), &r.bicubic),
        ];
        if let Some((a, b, e)) = &eroded {
            rows.push((a.clone(), &e.super_resolved));
            rows.push((b.clone(), &e.real));
        }
        for (name, s) in rows {
            writeln!(
                f,
                "{name}: breaching ×real median {:.2} (goal ≤ 1.5), max {:.2} (goal ≤ 3); slope EMD \
                 ×bicubic {:.2} (goal ≤ 0.5); spectrum closer than bicubic on {}/{n} tiles; curvature \
                 p99 ×real {:.2} (goal 0.8–1.25); low-pass RMSE ×bicubic {:.2}; depressions/km² {:.3} \
                 (real {:.3}); τ {:.2} (real {:.2}); edge-reaching share {:.3} (real {:.3})",
                s.breaching_ratio_median,
                s.breaching_ratio_max,
                s.slope_emd_ratio,
                s.spectrum_closer_tiles,
                s.curvature_p99_ratio,
                s.lowpass_rmse_ratio,
                s.depressions_per_km2_median,
                r.real_depressions_per_km2_median,
                s.area_exponent_median,
                r.real_area_exponent_median,
                s.edge_reaching_share_median,
                r.real_edge_reaching_share_median,
            )?;
        }
        if let Some(w) = r
            .tiles
            .iter()
            .max_by(|a, b| a.seam_contrast_p99.total_cmp(&b.seam_contrast_p99))
        {
            writeln!(
                f,
                "seam contrast (gradient p99 on seam cells ×the same cells stitched elsewhere) ≤ {:.2} \
                 on {} (95 % interval {:.2}–{:.2}; goal ≤ 1), median {:.2}; without the drainage \
                 stage ≤ {:.2}; seam cells ×the others ≤ {:.2} (the real terrain on the same cells \
                 ≤ {:.2})",
                w.seam_contrast_p99,
                w.tile,
                w.seam_contrast_p99_interval[0],
                w.seam_contrast_p99_interval[1],
                r.seam_contrast_p99_median,
                r.undrained_seam_contrast_p99_max,
                r.seam_gradient_p99_ratio_max,
                r.real_seam_gradient_p99_ratio_max
            )?;
        }
        Ok(())
    }
}
