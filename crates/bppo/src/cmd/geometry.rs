//! `bppo geometry`, `bppo entropy` and `bppo entropy check`.
//!
//! Input arrays are NPY files (f32 or f64): MU is [N, d]; LS is [d] (state-independent log sigma)
//! or [N, d]. All probabilities are fractions in [0, 1]. Bad input is an `Err` (exit 2);
//! `entropy check` returns exit 1 when a criterion fails.

use crate::ExitCode;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use geometry::cells::PolicyBatch;
use geometry::check::{EntropyCheckReport, run_entropy_check};
use geometry::entropy::EntropySummary;
use geometry::maps::{ActionBox, ActionMap, PerDimensionBox, SquashMap};
use geometry::margin::{AbsoluteMargin, RangeMargin};
use geometry::report::{GeometryReport, Margin};
use serde_json::{Value, json};

#[derive(Args, Debug)]
pub struct GeometryArgs {
    /// Policy means, NPY [N, d] (f32 or f64), latent coordinate.
    #[arg(long, value_name = "MU.npy")]
    pub mu: PathBuf,
    /// Policy log standard deviations, NPY [d] or [N, d].
    #[arg(long = "log-std", value_name = "LS.npy")]
    pub log_std: PathBuf,
    /// Action map: tanh01, tanh11, clip01 (clip to [0, 1]) or clip11 (clip to [-1, 1]).
    #[arg(long, value_enum)]
    pub map: ActionMap,
    /// Margins as fractions of the action range, comma-separated, each in (0, 0.5).
    #[arg(long, default_value = "0.05", conflicts_with = "absolute_margin", allow_hyphen_values = true)]
    pub margin: String,
    /// An absolute distance D from either bound of the map's box (instead of --margin).
    #[arg(long = "absolute-margin", value_name = "D", allow_hyphen_values = true)]
    pub absolute_margin: Option<String>,
    /// Lower bounds of a box that differs per dimension, NPY [d], for a clip map onto it instead of
    /// the map's own box (with --high): the report is clip01's on each dimension's unit
    /// coordinates, and a margin is a fraction of each dimension's range.
    #[arg(long, value_name = "LOW.npy", requires = "high", conflicts_with = "absolute_margin")]
    pub low: Option<PathBuf>,
    /// Upper bounds of that box, NPY [d] (with --low).
    #[arg(long, value_name = "HIGH.npy", requires = "low")]
    pub high: Option<PathBuf>,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct EntropyArgs {
    #[command(subcommand)]
    pub mode: Option<EntropyMode>,
    /// Policy means, NPY [N, d] (f32 or f64).
    #[arg(long, value_name = "MU.npy")]
    pub mu: Option<PathBuf>,
    /// Policy log standard deviations, NPY [d] or [N, d].
    #[arg(long = "log-std", value_name = "LS.npy")]
    pub log_std: Option<PathBuf>,
    /// Squashing map.
    #[arg(long, value_enum)]
    pub map: Option<SquashMap>,
    /// Estimator samples per state: 1 (one plain draw) or an even K (K/2 antithetic pairs).
    #[arg(long, default_value_t = 4)]
    pub samples: usize,
    /// Seed of the estimator's noise (ChaCha8, draws in state order).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Subcommand, Debug)]
pub enum EntropyMode {
    /// The appendix's numerical self-check of the antithetic estimator and the stable Jacobian.
    Check(EntropyCheckArgs),
}

#[derive(Args, Debug)]
pub struct EntropyCheckArgs {
    /// Estimator repeats per (mu, sigma, K) cell.
    #[arg(long, default_value_t = 20_000)]
    pub repeats: usize,
    /// Seed of the check's noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// An NPY array flattened in logical (C) order with its shape.
struct NpyArray {
    data: Vec<f64>,
    shape: Vec<usize>,
}

fn read_npy_f64(path: &Path, what: &str) -> Result<NpyArray> {
    use ndarray::ArrayD;
    use ndarray_npy::{ReadNpyError, read_npy};
    if !path.exists() {
        bail!("{what} file {} does not exist", path.display());
    }
    if path.is_dir() {
        bail!("{what} path {} is a directory, expected an NPY file", path.display());
    }
    let not_npy = |e: ReadNpyError| {
        anyhow::anyhow!("{what} file {} is not a readable NPY array of f32 or f64 ({e})", path.display())
    };
    let arr: ArrayD<f64> = match read_npy::<_, ArrayD<f64>>(path) {
        Ok(a) => a,
        Err(ReadNpyError::WrongDescriptor(_)) => read_npy::<_, ArrayD<f32>>(path).map_err(not_npy)?.mapv(f64::from),
        Err(e) => return Err(not_npy(e)),
    };
    Ok(NpyArray { shape: arr.shape().to_vec(), data: arr.iter().copied().collect() })
}

fn shape_str(s: &[usize]) -> String {
    format!("[{}]", s.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(", "))
}

/// Loads MU [N, d] and LS [d] or [N, d], rejecting empty, mis-shaped and non-finite input.
fn load_policy(mu_path: &Path, ls_path: &Path) -> Result<(Vec<f64>, Vec<f64>, usize, usize)> {
    let mu = read_npy_f64(mu_path, "MU")?;
    let ls = read_npy_f64(ls_path, "LS")?;
    if mu.shape.len() != 2 {
        bail!("MU {} has shape {}, expected a 2-D array [N, d]", mu_path.display(), shape_str(&mu.shape));
    }
    let (n, d) = (mu.shape[0], mu.shape[1]);
    if n == 0 || d == 0 {
        bail!(
            "MU {} has shape {}, expected N >= 1 states and d >= 1 dimensions",
            mu_path.display(),
            shape_str(&mu.shape)
        );
    }
    if !(ls.shape == [d] || ls.shape == [n, d]) {
        bail!(
            "LS {} has shape {}, expected [{d}] or [{n}, {d}] to match MU {}",
            ls_path.display(),
            shape_str(&ls.shape),
            shape_str(&mu.shape)
        );
    }
    for (name, path, arr) in [("MU", mu_path, &mu), ("LS", ls_path, &ls)] {
        if let Some((k, v)) = arr.data.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            let at = if arr.shape.len() == 2 { format!("[{}, {}]", k / d, k % d) } else { format!("[{k}]") };
            bail!("{name} {} has a non-finite entry {v} at {at}, expected finite numbers", path.display());
        }
    }
    Ok((mu.data, ls.data, n, d))
}

fn parse_f64(s: &str, what: &str) -> Result<f64> {
    s.trim().parse::<f64>().map_err(|_| anyhow::anyhow!("{what} {s:?} is not a number"))
}

/// The margins of one `bppo geometry` call, in the convention the user named.
enum MarginSpec {
    Range(Vec<RangeMargin>),
    Absolute(AbsoluteMargin),
}

fn parse_margins(args: &GeometryArgs, bx: &ActionBox) -> Result<MarginSpec> {
    if let Some(d) = &args.absolute_margin {
        let v = parse_f64(d, "--absolute-margin")?;
        let m = AbsoluteMargin::new(v).map_err(|e| anyhow::anyhow!("--absolute-margin: {e}"))?;
        m.check_fits(bx).map_err(|e| anyhow::anyhow!("--absolute-margin: {e}"))?;
        return Ok(MarginSpec::Absolute(m));
    }
    let mut out = Vec::new();
    for part in args.margin.split(',') {
        let v = parse_f64(part, "--margin")?;
        out.push(RangeMargin::new(v).map_err(|e| anyhow::anyhow!("--margin: {e}"))?);
    }
    Ok(MarginSpec::Range(out))
}

/// The box of `--low` and `--high`, NPY vectors.
fn load_box(low: &Path, high: &Path) -> Result<PerDimensionBox> {
    let (lo, hi) = (read_npy_f64(low, "LOW")?, read_npy_f64(high, "HIGH")?);
    for (name, path, arr) in [("LOW", low, &lo), ("HIGH", high, &hi)] {
        if arr.shape.len() != 1 {
            bail!("{name} {} has shape {}, expected a 1-D array [d]", path.display(), shape_str(&arr.shape));
        }
    }
    PerDimensionBox::new(lo.data, hi.data).map_err(|e| anyhow::anyhow!("--low/--high: {e}"))
}

pub fn run_geometry(args: GeometryArgs) -> Result<ExitCode> {
    let per_dimension = match (&args.low, &args.high) {
        (Some(low), Some(high)) => Some(load_box(low, high)?),
        _ => None,
    };
    let (mu, ls, n, d) = load_policy(&args.mu, &args.log_std)?;
    let (map, mu, ls) = match &per_dimension {
        None => (args.map, mu, ls),
        Some(b) => b.clip_rows(args.map, &mu, &ls, d).map_err(|e| anyhow::anyhow!("--low/--high: {e}"))?,
    };
    let bx = map.action_box();
    let margins: Vec<Margin> = match parse_margins(&args, &bx)? {
        MarginSpec::Range(ms) => ms.into_iter().map(Margin::Range).collect(),
        MarginSpec::Absolute(a) => vec![Margin::Absolute(a)],
    };
    let batch = PolicyBatch::new(&mu, &ls, n, d)?;
    let report = GeometryReport::compute(map.boundary(), &batch, &margins)?;

    if args.json {
        let mut out = match serde_json::to_value(&report)? {
            Value::Object(m) => m,
            _ => unreachable!("a report is an object"),
        };
        out.insert("map".into(), json!(map.name()));
        out.insert("log_std_shape".into(), json!(if ls.len() == d { vec![d] } else { vec![n, d] }));
        println!("{}", Value::Object(out));
        return Ok(ExitCode::SUCCESS);
    }
    let ls_shape = if ls.len() == d && n != 1 {
        "[d]"
    } else if ls.len() == d {
        "[d] (N = 1)"
    } else {
        "[N, d]"
    };
    let box_label = match &per_dimension {
        Some(_) => "per dimension, each on [0, 1]".to_string(),
        None => format!("[{}, {}]", bx.lo, bx.hi),
    };
    println!("map {}  N = {n}  d = {d}  log_std {ls_shape}  box {box_label}", map.name());
    println!("{:<18} {:>9} {:>9} {:>9} {:>9} {:>10}", "", "P11", "P10", "P01", "P00", "I");
    for row in &report.margins {
        let label = match (row.margin, row.absolute_margin) {
            (Some(m), _) => format!("margin {m}"),
            (None, Some(a)) => format!("absolute {a}"),
            (None, None) => unreachable!("a row has a margin"),
        };
        let c = &row.cells;
        println!("{label:<18} {:>9.5} {:>9.5} {:>9.5} {:>9.5} {:>10.5}", c.p11, c.p10, c.p01, c.p00, c.interaction);
    }
    if let Some(a) = &report.atoms {
        println!(
            "{:<18} {:>9.5} {:>9.5} {:>9.5} {:>9.5} {:>10.5}",
            "atoms (at bounds)", a.p11, a.p10, a.p01, a.p00, a.interaction
        );
    }
    let q = &report.abs_mu_quantiles;
    println!(
        "E|mu| {:.5}   |mu| p90 {:.5}  p95 {:.5}  p99 {:.5}   frac mu outside [{}, {}] {:.5}   mean log sigma {:.5}",
        report.mean_abs_mu,
        q.p90,
        q.p95,
        q.p99,
        report.outside_box[0],
        report.outside_box[1],
        report.frac_mu_outside,
        report.mean_log_std
    );
    Ok(ExitCode::SUCCESS)
}

pub fn run_entropy(args: EntropyArgs) -> Result<ExitCode> {
    if let Some(EntropyMode::Check(c)) = args.mode {
        return run_entropy_check_cmd(c);
    }
    let (Some(mu_path), Some(ls_path), Some(map)) = (&args.mu, &args.log_std, args.map) else {
        bail!("bppo entropy needs --mu MU.npy, --log-std LS.npy and --map tanh01|tanh11 (or the `check` subcommand)");
    };
    let k = args.samples;
    if !(k == 1 || (k >= 2 && k.is_multiple_of(2))) {
        bail!("--samples {k} is not valid, expected 1 or an even number >= 2 (antithetic pairs)");
    }
    let (mu, ls, n, d) = load_policy(mu_path, ls_path)?;
    let batch = PolicyBatch::new(&mu, &ls, n, d)?;
    let summary = EntropySummary::compute(map, &batch, k, args.seed)?;
    let EntropySummary {
        latent_entropy: h_u,
        executed_entropy_quadrature: h_quad,
        executed_entropy_estimate: h_est,
        grad_mu_quadrature: ref gm_q,
        grad_mu_estimate: ref gm_e,
        grad_log_std_quadrature: ref gs_q,
        grad_log_std_estimate: ref gs_e,
        ..
    } = summary;
    if args.json {
        // Through a JSON value: keys in sorted order, as this command has always printed them.
        let out = serde_json::to_value(&summary)?;
        println!("{out}");
        return Ok(ExitCode::SUCCESS);
    }
    println!("map {}  N = {n}  d = {d}  K = {k}  seed {}", map.name(), args.seed);
    println!("latent entropy H(u)              {h_u:.10}");
    println!("executed entropy H(a), quadrature {h_quad:.10}");
    println!("executed entropy H(a), estimate   {h_est:.10}");
    println!("{:>5} {:>14} {:>14} {:>14} {:>14}", "i", "dH/dmu quad", "dH/dmu est", "dH/dlogs quad", "dH/dlogs est");
    for i in 0..d {
        println!("{i:>5} {:>14.8} {:>14.8} {:>14.8} {:>14.8}", gm_q[i], gm_e[i], gs_q[i], gs_e[i]);
    }
    Ok(ExitCode::SUCCESS)
}

fn run_entropy_check_cmd(args: EntropyCheckArgs) -> Result<ExitCode> {
    if args.repeats < 100 {
        bail!("--repeats {} is too few, expected at least 100", args.repeats);
    }
    let report = run_entropy_check(SquashMap::Tanh01, args.repeats, args.seed);
    if args.json {
        println!("{}", serde_json::to_string(&report).context("serializing the check report")?);
    } else {
        print!("{}", render_check(&report));
    }
    Ok(if report.passed { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

/// The human-readable check table (also pasted into docs/entropy-check.md).
fn render_check(r: &EntropyCheckReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "bppo entropy check: map {}, {} repeats per cell, seed {}", r.map.name(), r.repeats, r.seed);
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "K = 1 is one plain draw; K >= 2 is K/2 antithetic pairs. z = (mean - quad) / SE; ratio = std_K sqrt(K/2) / std_2 (tol: 5 SE of the ratio)."
    );
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "| mu | sigma | K | H(a) quad | H(a) mean | H(a) std | z | ratio | tol | dH/dmu quad | mean | z | dH/dlog s quad | mean | z |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for row in &r.rows {
        let ratio = row.std_ratio_to_k2.map(|x| format!("{x:.3}")).unwrap_or_else(|| "-".into());
        let tol = row.std_ratio_tolerance.map(|x| format!("{x:.3}")).unwrap_or_else(|| "-".into());
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.6} | {:.6} | {:.3e} | {:+.2} | {} | {} | {:.6} | {:.6} | {:+.2} | {:.6} | {:.6} | {:+.2} |",
            row.mu,
            row.sigma,
            row.k,
            row.entropy.quadrature,
            row.entropy.mean,
            row.entropy.std,
            row.entropy.z,
            ratio,
            tol,
            row.grad_mu.quadrature,
            row.grad_mu.mean,
            row.grad_mu.z,
            row.grad_log_std.quadrature,
            row.grad_log_std.mean,
            row.grad_log_std.z
        );
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "quadrature: max |adaptive G7K15 - trapezoid| = {:.3e} (all sigma)",
        r.adaptive_vs_trapezoid_max_abs_diff
    );
    let _ = writeln!(
        s,
        "quadrature: max |adaptive G7K15 - 150-node Gauss-Hermite| = {:.3e} (sigma <= 1), {:.3e} (all sigma, informational)",
        r.adaptive_vs_gauss_hermite_max_abs_diff_sigma_le_1, r.adaptive_vs_gauss_hermite_max_abs_diff
    );
    let _ = writeln!(s, "affine: max |H(tanh11) - H(tanh01) - log 2| = {:.3e}", r.affine_shift_max_abs_err);
    let _ = writeln!(s);
    let _ = writeln!(s, "| u | stable l01(u) | stable l11(u) | naive log(1 - tanh^2 u) |");
    let _ = writeln!(s, "|---|---|---|---|");
    for j in &r.jacobian {
        let _ = writeln!(s, "| {} | {:.12} | {:.12} | {} |", j.u, j.stable_01, j.stable_11, j.naive_11);
    }
    let _ = writeln!(s);
    if r.passed {
        let _ =
            writeln!(s, "PASS: no drift with K, std shrinks like 1/sqrt(K), quadratures agree, stable Jacobian finite");
    } else {
        let _ = writeln!(s, "FAIL: {} criteria", r.failures.len());
        for f in &r.failures {
            let _ = writeln!(s, "  {f}");
        }
    }
    s
}
