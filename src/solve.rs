//! Small numerical solvers shared by the fits (no cell knowledge).

/// Iterations of [`levenberg_marquardt`] at most.
pub const LM_ITERATIONS: usize = 30;

/// Minimise the sum of squares of `f` from `x0` (forward-difference
/// Jacobian; at most [`LM_ITERATIONS`] iterations).
pub fn levenberg_marquardt(f: &dyn Fn(&[f64]) -> Vec<f64>, x0: Vec<f64>) -> Vec<f64> {
    use nalgebra::{DMatrix, DVector};
    let n = x0.len();
    let mut x = x0;
    let mut r = DVector::from_vec(f(&x));
    let mut cost = r.norm_squared();
    let mut lambda = 1e-3;
    for _ in 0..LM_ITERATIONS {
        let mut jac = DMatrix::zeros(r.len(), n);
        for k in 0..n {
            let h = 1e-6 * x[k].abs().max(1e-3);
            let mut xp = x.clone();
            xp[k] += h;
            let rp = DVector::from_vec(f(&xp));
            if rp.len() != r.len() {
                return x;
            }
            jac.set_column(k, &((rp - &r) / h));
        }
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * &r;
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj.clone();
            for k in 0..n {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-9);
            }
            let Some(step) = a.lu().solve(&(-&jtr)) else {
                lambda *= 10.0;
                continue;
            };
            let xn: Vec<f64> = x.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
            let rn = DVector::from_vec(f(&xn));
            let cn = rn.norm_squared();
            if cn.is_finite() && cn < cost {
                let done = (cost - cn) < 1e-10 * cost.max(1e-12);
                (x, r, cost) = (xn, rn, cn);
                lambda = (lambda / 3.0).max(1e-9);
                improved = !done;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levenberg_marquardt_finds_the_least_squares_line_and_a_curved_minimum() {
        // a line through noisy-free points: exact
        let xs = [0.0, 1.0, 2.0, 3.0, 4.0];
        let line = |p: &[f64]| {
            xs.iter()
                .map(|x| p[0] + p[1] * x - (2.0 + 0.5 * x))
                .collect()
        };
        let p = levenberg_marquardt(&line, vec![0.0, 0.0]);
        assert!(
            (p[0] - 2.0).abs() < 1e-6 && (p[1] - 0.5).abs() < 1e-6,
            "{p:?}"
        );
        // Rosenbrock as residuals: (1 - x, 10 (y - x^2)), minimum at (1, 1)
        let rosen = |p: &[f64]| vec![1.0 - p[0], 10.0 * (p[1] - p[0] * p[0])];
        let p = levenberg_marquardt(&rosen, vec![-1.2, 1.0]);
        assert!(
            (p[0] - 1.0).abs() < 1e-4 && (p[1] - 1.0).abs() < 1e-4,
            "{p:?}"
        );
        // residuals whose count changes: the start comes back unchanged
        let odd = |p: &[f64]| vec![0.0; if p[0] == 3.0 { 2 } else { 3 }];
        assert_eq!(levenberg_marquardt(&odd, vec![3.0]), vec![3.0]);
    }
}
