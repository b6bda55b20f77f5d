use geometry::entropy::*;
use geometry::maps::SquashMap;
fn main() {
    for s in [0.05f64, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0] {
        let mut md = 0.0f64;
        for mu in [0.0, 0.75, 1.5, 3.0] {
            let a = executed_entropy_component(SquashMap::Tanh01, mu, s.ln(), QuadratureMethod::Adaptive);
            let b = executed_entropy_component(SquashMap::Tanh01, mu, s.ln(), QuadratureMethod::GaussHermite);
            md = md.max((a.entropy-b.entropy).abs()).max((a.grad_mu-b.grad_mu).abs()).max((a.grad_log_std-b.grad_log_std).abs());
        }
        println!("sigma {s}: {md:e}");
    }
}
