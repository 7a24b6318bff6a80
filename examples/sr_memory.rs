//! Peak memory of SuperResolve on a large world: a smooth terrain of
//! `SIZE / FACTOR` cells super-resolved FACTOR× to SIZE² by MODEL (patches
//! made and stitched row by row), then the process's peak resident set
//! (VmHWM) and the time:
//! `cargo run --release --example sr_memory -- MODEL SIZE [FACTOR]`.
use std::path::PathBuf;
use std::time::Instant;

fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: f64 = s
        .lines()
        .find(|l| l.starts_with("VmHWM:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(args.len() >= 2, "usage: sr_memory MODEL SIZE [FACTOR]");
    let model = styledem::nets::Model::load(&PathBuf::from(&args[0]))?;
    let size: usize = args[1].parse()?;
    let factor: usize = args.get(2).map_or(Ok(6), |f| f.parse())?;
    let n = size / factor;
    let cell = model.card.cell_size_m * factor as f64;
    let data = (0..n * n)
        .map(|i| {
            let (x, y) = ((i % n) as f32, (i / n) as f32);
            900.0 + 600.0 * (x / 23.0).sin() * (y / 31.0).cos() + 150.0 * ((x + y) / 7.0).sin()
        })
        .collect();
    let low = styledem::Heightfield::new(n, n, data, cell)?;
    let before = peak_rss_mib().unwrap_or(0.0);
    let t = Instant::now();
    let opts = styledem::pipeline::Options {
        noise: styledem::nets::Noise::Const,
        ..Default::default()
    };
    let out = styledem::pipeline::super_resolve(&model, &low, &opts, &styledem::pipeline::NoCache)?;
    println!(
        "{}² → {}² ({} m cells): {:.1} s, peak RSS {:.0} MiB (before the run {:.0} MiB)",
        n,
        out.width(),
        model.card.cell_size_m,
        t.elapsed().as_secs_f64(),
        peak_rss_mib().unwrap_or(0.0),
        before
    );
    Ok(())
}
