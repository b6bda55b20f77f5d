//! `bppo geometry`, `bppo entropy`, `bppo entropy check`: JSON shapes, values against closed
//! forms, and exit status 2 with a one-line error for every kind of bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use ndarray::{Array1, Array2, Array3};
use ndarray_npy::write_npy;
use serde_json::Value;

fn bppo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bppo")).args(args).output().expect("bppo runs")
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

struct Inputs {
    _dir: tempfile::TempDir,
    root: PathBuf,
}

impl Inputs {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        // N = 4, d = 2.
        let mu = Array2::from_shape_vec((4, 2), vec![0.0, 2.0, -3.0, 0.5, 1.0, -0.2, 0.6, 4.0]).unwrap();
        write_npy(root.join("mu.npy"), &mu).unwrap();
        write_npy(root.join("mu32.npy"), &mu.mapv(|x| x as f32)).unwrap();
        write_npy(root.join("ls.npy"), &Array1::from(vec![-0.5, 0.2])).unwrap();
        write_npy(root.join("ls_nd.npy"), &Array2::from_elem((4, 2), -0.5)).unwrap();
        write_npy(root.join("zeros_mu.npy"), &Array2::<f64>::zeros((3, 2))).unwrap();
        write_npy(root.join("zero_ls.npy"), &Array1::<f64>::zeros(2)).unwrap();
        write_npy(root.join("ls_bad.npy"), &Array1::from(vec![0.0, 0.0, 0.0])).unwrap();
        write_npy(root.join("mu3d.npy"), &Array3::<f64>::zeros((2, 2, 2))).unwrap();
        write_npy(root.join("mu_n0.npy"), &Array2::<f64>::zeros((0, 2))).unwrap();
        write_npy(root.join("mu_d0.npy"), &Array2::<f64>::zeros((3, 0))).unwrap();
        write_npy(root.join("ls_d0.npy"), &Array1::<f64>::zeros(0)).unwrap();
        write_npy(root.join("mu_nan.npy"), &Array2::from_shape_vec((2, 2), vec![0.0, f64::NAN, 1.0, 0.0]).unwrap())
            .unwrap();
        write_npy(root.join("ls_inf.npy"), &Array1::from(vec![0.0, f64::INFINITY])).unwrap();
        write_npy(root.join("mu_int.npy"), &Array2::<i32>::zeros((2, 2))).unwrap();
        write_npy(root.join("low.npy"), &Array1::from(vec![-2.0, 0.0])).unwrap();
        write_npy(root.join("high.npy"), &Array1::from(vec![2.0, 8.0])).unwrap();
        write_npy(root.join("low3.npy"), &Array1::from(vec![-2.0, 0.0, 1.0])).unwrap();
        write_npy(root.join("high3.npy"), &Array1::from(vec![2.0, 8.0, 5.0])).unwrap();
        std::fs::write(root.join("not.npy"), "this is not an npy file\n").unwrap();
        Inputs { _dir: dir, root }
    }
    fn path(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }
}

fn json_of(out: &Output) -> Value {
    assert!(out.status.success(), "status {:?}, stderr {}", out.status, String::from_utf8_lossy(&out.stderr));
    let s = String::from_utf8(out.stdout.clone()).unwrap();
    assert_eq!(s.trim().lines().count(), 1, "exactly one JSON object: {s}");
    serde_json::from_str(s.trim()).expect("valid JSON")
}

fn phi(x: f64) -> f64 {
    0.5 * libm_erfc(-x / std::f64::consts::SQRT_2)
}

/// erfc through the geometry crate's normal CDF (independent closed form checked there).
fn libm_erfc(x: f64) -> f64 {
    2.0 * geometry::special::normal_cdf(-x * std::f64::consts::SQRT_2)
}

#[test]
fn geometry_json_shape_for_tanh_and_values_match_eq_p11() {
    let i = Inputs::new();
    let v = json_of(&bppo(&[
        "geometry",
        "--mu",
        p(&i.path("mu.npy")),
        "--log-std",
        p(&i.path("ls.npy")),
        "--map",
        "tanh01",
        "--margin",
        "0.05,0.01",
        "--json",
    ]));
    assert_eq!(v["map"], "tanh01");
    assert_eq!(v["n_states"], 4);
    assert_eq!(v["action_dim"], 2);
    let margins = v["margins"].as_array().unwrap();
    assert_eq!(margins.len(), 2);
    assert_eq!(margins[0]["margin"], 0.05);
    assert_eq!(margins[1]["margin"], 0.01);
    for key in ["p11", "p10", "p01", "p00", "interaction"] {
        assert!(margins[0][key].is_f64(), "{key}");
    }
    assert!(v.get("atoms").is_none(), "no atoms for tanh maps");
    for key in ["p90", "p95", "p99"] {
        assert!(v["abs_mu_quantiles"][key].is_f64());
    }
    for key in ["mean_abs_mu", "mean_log_std", "frac_mu_outside"] {
        assert!(v[key].is_f64(), "{key}");
    }
    // Closed-form values: eq:p11 per component, averaged.
    let mu = [0.0, 2.0, -3.0, 0.5, 1.0, -0.2, 0.6, 4.0];
    let ls = [-0.5f64, 0.2];
    let u = 0.9f64.atanh();
    let p11: f64 = mu
        .iter()
        .enumerate()
        .map(|(k, m)| {
            let s = ls[k % 2].exp();
            phi((-u - m) / s) + 1.0 - phi((u - m) / s)
        })
        .sum::<f64>()
        / 8.0;
    assert!((margins[0]["p11"].as_f64().unwrap() - p11).abs() < 1e-12);
    assert_eq!(margins[0]["p10"].as_f64().unwrap(), 3.0 / 8.0); // 2.0, -3.0, 4.0
    assert!((v["mean_abs_mu"].as_f64().unwrap() - 11.3 / 8.0).abs() < 1e-12);
    assert!((v["mean_log_std"].as_f64().unwrap() - (-0.15)).abs() < 1e-12);
    // NumPy linear percentiles of |mu| = sorted [0, 0.2, 0.5, 0.6, 1, 2, 3, 4]: p90 at h = 6.3.
    assert!((v["abs_mu_quantiles"]["p90"].as_f64().unwrap() - 3.3).abs() < 1e-12);
}

#[test]
fn geometry_json_for_clip_has_atoms_and_f32_and_state_dependent_std_work() {
    let i = Inputs::new();
    let v = json_of(&bppo(&[
        "geometry",
        "--mu",
        p(&i.path("mu32.npy")),
        "--log-std",
        p(&i.path("ls_nd.npy")),
        "--map",
        "clip01",
        "--json",
    ]));
    assert_eq!(v["map"], "clip01");
    for key in ["p11", "p10", "p01"] {
        assert!(v["atoms"][key].is_f64(), "atoms.{key}");
    }
    // Means outside [0, 1]: 2.0, -3.0, -0.2, 4.0.
    assert_eq!(v["frac_mu_outside"].as_f64().unwrap(), 0.5);
    // Mean-only atom: on or outside the box (0.0 and 1.0 sit exactly on a bound).
    assert_eq!(v["atoms"]["p10"].as_f64().unwrap(), 0.75);
    let p = v["atoms"]["p01"].as_f64().unwrap();
    let s = (-0.5f64).exp();
    assert!((p - 2.0 * phi(-0.5 / s)).abs() < 1e-12, "atom P01 at the centre 0.5");
}

#[test]
fn a_clip_map_on_a_per_dimension_box_matches_the_normal_cdf_per_dimension() {
    let i = Inputs::new();
    let v = json_of(&bppo(&[
        "geometry",
        "--mu",
        p(&i.path("mu.npy")),
        "--log-std",
        p(&i.path("ls.npy")),
        "--map",
        "clip11",
        "--low",
        p(&i.path("low.npy")),
        "--high",
        p(&i.path("high.npy")),
        "--json",
    ]));
    assert_eq!(v["map"], "clip01");
    // Directly on the original coordinates: dimension i's band is 5% of its own range.
    let (mu, ls, low, high) = ([0.0, 2.0, -3.0, 0.5, 1.0, -0.2, 0.6, 4.0], [-0.5f64, 0.2], [-2.0, 0.0], [2.0, 8.0]);
    let (mut p11, mut p10, mut p01) = (0.0, 0.0, 0.0);
    for s in 0..4 {
        for d in 0..2 {
            let m = 0.05 * (high[d] - low[d]);
            let (a, b, sd) = (low[d] + m, high[d] - m, ls[d].exp());
            let near = |c: f64| phi((a - c) / sd) + 1.0 - phi((b - c) / sd);
            p11 += near(mu[s * 2 + d]);
            p10 += f64::from(!(a..=b).contains(&mu[s * 2 + d]));
            p01 += near(0.5 * (low[d] + high[d]));
        }
    }
    let cells = &v["margins"][0];
    for (key, want) in [("p11", p11 / 8.0), ("p10", p10 / 8.0), ("p01", p01 / 8.0)] {
        let got = cells[key].as_f64().unwrap();
        assert!((got - want).abs() < 1e-10, "{key}: {got} vs {want}");
    }
}

#[test]
fn absolute_margin_entries_carry_absolute_margin() {
    let i = Inputs::new();
    for map in ["clip11", "tanh11"] {
        let v = json_of(&bppo(&[
            "geometry",
            "--mu",
            p(&i.path("mu.npy")),
            "--log-std",
            p(&i.path("ls.npy")),
            "--map",
            map,
            "--absolute-margin",
            "0.05",
            "--json",
        ]));
        let m = &v["margins"][0];
        assert_eq!(m["absolute_margin"], 0.05);
        assert!(m.get("margin").is_none());
    }
    // On [-1, 1] an absolute 0.05 is a 2.5% range margin: |y| >= 0.95.
    let v = json_of(&bppo(&[
        "geometry",
        "--mu",
        p(&i.path("mu.npy")),
        "--log-std",
        p(&i.path("ls.npy")),
        "--map",
        "tanh11",
        "--absolute-margin",
        "0.05",
        "--json",
    ]));
    assert!((v["margins"][0]["latent_threshold"].as_f64().unwrap() - 0.95f64.atanh()).abs() < 1e-12);
}

#[test]
fn geometry_text_table_prints() {
    let i = Inputs::new();
    let out = bppo(&["geometry", "--mu", p(&i.path("mu.npy")), "--log-std", p(&i.path("ls.npy")), "--map", "clip11"]);
    assert!(out.status.success());
    let s = String::from_utf8(out.stdout).unwrap();
    assert!(s.contains("P11") && s.contains("atoms") && s.contains("E|mu|"), "{s}");
}

#[test]
fn entropy_json_keys_and_consistency() {
    let i = Inputs::new();
    let v = json_of(&bppo(&[
        "entropy",
        "--mu",
        p(&i.path("mu.npy")),
        "--log-std",
        p(&i.path("ls.npy")),
        "--map",
        "tanh01",
        "--samples",
        "4",
        "--seed",
        "3",
        "--json",
    ]));
    for key in ["latent_entropy", "executed_entropy_quadrature", "executed_entropy_estimate"] {
        assert!(v[key].is_f64(), "{key}");
    }
    for key in ["grad_mu_quadrature", "grad_mu_estimate", "grad_log_std_quadrature", "grad_log_std_estimate"] {
        assert_eq!(v[key].as_array().unwrap().len(), 2, "{key}");
    }
    let hu = v["latent_entropy"].as_f64().unwrap();
    let want = -0.5 + 0.2 + (2.0 * std::f64::consts::PI * std::f64::consts::E).ln();
    assert!((hu - want).abs() < 1e-12);
    assert!(v["executed_entropy_quadrature"].as_f64().unwrap() < hu);
    // Deterministic per seed.
    let again = json_of(&bppo(&[
        "entropy",
        "--mu",
        p(&i.path("mu.npy")),
        "--log-std",
        p(&i.path("ls.npy")),
        "--map",
        "tanh01",
        "--samples",
        "4",
        "--seed",
        "3",
        "--json",
    ]));
    assert_eq!(v, again);
    // Zero means: the antithetic mean gradient is exactly zero, as is the quadrature one.
    let z = json_of(&bppo(&[
        "entropy",
        "--mu",
        p(&i.path("zeros_mu.npy")),
        "--log-std",
        p(&i.path("zero_ls.npy")),
        "--map",
        "tanh11",
        "--json",
    ]));
    for g in z["grad_mu_estimate"].as_array().unwrap().iter().chain(z["grad_mu_quadrature"].as_array().unwrap()) {
        assert!(g.as_f64().unwrap().abs() < 1e-15);
    }
}

#[test]
fn entropy_check_passes() {
    let out = bppo(&["entropy", "check"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stdout));
    let s = String::from_utf8(out.stdout).unwrap();
    assert!(s.contains("PASS"));
    let v = json_of(&bppo(&["entropy", "check", "--json", "--repeats", "4000"]));
    assert_eq!(v["passed"], true);
    assert_eq!(v["rows"].as_array().unwrap().len(), 96);
}

fn assert_bad_input(args: &[&str], needle: &str) {
    let out = bppo(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "args {args:?}: stderr {err}");
    assert!(!err.contains("panicked"), "panic for {args:?}: {err}");
    assert!(out.stdout.is_empty(), "nothing on stdout for {args:?}");
    assert_eq!(err.trim().lines().count(), 1, "one-line error for {args:?}: {err}");
    assert!(err.contains(needle), "error for {args:?} should mention {needle:?}: {err}");
}

#[test]
fn bad_input_exits_2_with_a_one_line_error() {
    let i = Inputs::new();
    let mu = i.path("mu.npy");
    let ls = i.path("ls.npy");
    let g = |mu: &Path, ls: &Path, extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> =
            ["geometry", "--mu", p(mu), "--log-std", p(ls)].iter().map(|s| s.to_string()).collect();
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let run = |args: Vec<String>, needle: &str| {
        let refs: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        assert_bad_input(&refs, needle);
    };
    run(g(&i.path("missing.npy"), &ls, &["--map", "tanh01"]), "does not exist");
    run(g(&i.path("not.npy"), &ls, &["--map", "tanh01"]), "not a readable NPY");
    run(g(&i.path("mu_int.npy"), &ls, &["--map", "tanh01"]), "not a readable NPY");
    run(g(&i.path("mu3d.npy"), &ls, &["--map", "tanh01"]), "[2, 2, 2]");
    run(g(&mu, &i.path("ls_bad.npy"), &["--map", "tanh01"]), "[3]");
    run(g(&i.path("mu_n0.npy"), &ls, &["--map", "tanh01"]), "N >= 1");
    run(g(&i.path("mu_d0.npy"), &i.path("ls_d0.npy"), &["--map", "tanh01"]), "d >= 1");
    run(g(&i.path("mu_nan.npy"), &ls, &["--map", "tanh01"]), "NaN");
    run(g(&mu, &i.path("ls_inf.npy"), &["--map", "tanh01"]), "inf");
    run(g(&mu, &ls, &["--map", "tanh"]), "'tanh'");
    for bad in ["0", "0.5", "-0.1", "0.7", "nan"] {
        run(g(&mu, &ls, &["--map", "tanh01", "--margin", bad]), "margin");
    }
    run(g(&mu, &ls, &["--map", "tanh01", "--margin", "0.05,abc"]), "\"abc\"");
    run(g(&mu, &ls, &["--map", "clip01", "--absolute-margin", "0.5"]), "absolute margin");
    run(g(&mu, &ls, &["--map", "clip01", "--absolute-margin", "-1"]), "absolute margin");
    let (low, high, low3, high3) = (i.path("low.npy"), i.path("high.npy"), i.path("low3.npy"), i.path("high3.npy"));
    let bx = |map: &str, low: &Path, high: &Path| g(&mu, &ls, &["--map", map, "--low", p(low), "--high", p(high)]);
    run(bx("tanh11", &low, &high), "a clip map");
    run(bx("clip11", &high, &low), "low < high");
    run(bx("clip11", &low3, &high3), "one bound per action dimension (2)");
    run(bx("clip11", &low3, &high), "same length");
    run(bx("clip11", &mu, &high), "1-D array");
    run(g(&mu, &ls, &["--map", "clip11", "--low", p(&low)]), "--high");
    // entropy
    let e = |extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> =
            ["entropy", "--mu", p(&mu), "--log-std", p(&ls)].iter().map(|s| s.to_string()).collect();
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    run(e(&["--map", "clip01"]), "'clip01'");
    run(e(&["--map", "tanh01", "--samples", "3"]), "--samples 3");
    run(e(&["--map", "tanh01", "--samples", "0"]), "--samples 0");
    run(vec!["entropy".into(), "--map".into(), "tanh01".into()], "--mu");
    run(
        vec![
            "entropy".into(),
            "--mu".into(),
            p(&i.path("mu_nan.npy")).into(),
            "--log-std".into(),
            p(&ls).into(),
            "--map".into(),
            "tanh01".into(),
        ],
        "NaN",
    );
}

/// An instruction-set override that names no level is refused before any work; a valid one runs.
#[test]
fn a_bad_simd_override_exits_2_and_a_valid_one_runs() {
    let run = |value: &str| {
        Command::new(env!("CARGO_BIN_EXE_bppo"))
            .args(["entropy", "check", "--json", "--repeats", "200"])
            .env("BPPO_SIMD", value)
            .output()
            .expect("bppo runs")
    };
    let out = run("sse9");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("BPPO_SIMD = \"sse9\"") && err.contains("avx2-fma"), "{err}");
    for value in ["portable", "avx512"] {
        let out = run(value);
        assert_eq!(out.status.code(), Some(0), "BPPO_SIMD={value}: {}", String::from_utf8_lossy(&out.stderr));
    }
}
