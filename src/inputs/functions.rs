//! OpenSim's one-argument `Function` types as used in coupler constraints:
//! value and first derivative, evaluated the way OpenSim 4.6 evaluates them
//! (SimmSpline, and NaturalCubicSpline which OpenSim reads as SimmSpline: the
//! Forsythe–Malcolm–Moler cubic with linear extrapolation; GCVSpline with
//! error variance 0: the natural interpolating spline of degree 2m−1; the
//! segment of an interior knot found by OpenSim's own binary search).
//! `tools/coupler_case` writes OpenSim's `calcValue`/`calcDerivative` for each
//! type, and `tests/integration/constrained.rs` compares against them.

use roxmltree::Node;

#[derive(Debug, Clone)]
pub enum Function {
    /// slope · x + intercept.
    Linear {
        slope: f64,
        intercept: f64,
    },
    Constant(f64),
    /// Coefficients from the highest order down (OpenSim's order).
    Polynomial(Vec<f64>),
    PiecewiseLinear {
        x: Vec<f64>,
        y: Vec<f64>,
    },
    /// Piecewise cubic y + b·dx + c·dx² + d·dx³ on [x_i, x_{i+1}].
    Cubic(CubicSpline),
    /// Natural interpolating spline of degree 2k−1 (GCVSpline, smoothing 0).
    Natural(NaturalSpline),
    Multiplier {
        scale: f64,
        inner: Box<Function>,
    },
}

impl Function {
    /// Parses the function element (e.g. `<SimmSpline>`). Errors name the element.
    pub fn parse(node: Node) -> Result<Function, String> {
        let tag = node.tag_name().name();
        let nums = |t: &str| child_nums(node, t);
        match tag {
            "LinearFunction" => {
                let c = nums("coefficients")?;
                if c.len() != 2 {
                    return Err(format!(
                        "LinearFunction: <coefficients> needs 2 values (slope, intercept), has {}",
                        c.len()
                    ));
                }
                Ok(Function::Linear {
                    slope: c[0],
                    intercept: c[1],
                })
            }
            "Constant" => {
                let v = nums("value")?;
                if v.len() != 1 {
                    return Err("Constant: <value> needs one number".into());
                }
                Ok(Function::Constant(v[0]))
            }
            "PolynomialFunction" => {
                let c = nums("coefficients")?;
                if c.is_empty() {
                    return Err("PolynomialFunction: no coefficients".into());
                }
                Ok(Function::Polynomial(c))
            }
            "PiecewiseLinearFunction" => {
                let (x, y) = knots(node)?;
                Ok(Function::PiecewiseLinear { x, y })
            }
            // OpenSim 4.6 reads <NaturalCubicSpline> as a SimmSpline.
            "SimmSpline" | "NaturalCubicSpline" => {
                let (x, y) = knots(node)?;
                Ok(Function::Cubic(CubicSpline::fmm(x, y)))
            }
            "GCVSpline" => gcv_spline(node),
            "MultiplierFunction" => {
                let scale = nums("scale")?;
                let inner = node
                    .children()
                    .find(|c| c.has_tag_name("function"))
                    .and_then(|f| f.children().find(|c| c.is_element()))
                    .ok_or_else(|| "MultiplierFunction: <function> is empty".to_string())?;
                Ok(Function::Multiplier {
                    scale: scale.first().copied().unwrap_or(1.0),
                    inner: Box::new(Function::parse(inner)?),
                })
            }
            other => Err(format!(
                "function type '{other}' is not supported (supported: LinearFunction, Constant, \
                 PolynomialFunction, PiecewiseLinearFunction, SimmSpline, NaturalCubicSpline, \
                 GCVSpline, MultiplierFunction)"
            )),
        }
    }

    /// A Constant, possibly scaled: OpenSim 4.6 does not enforce such a coupler
    /// as q_dep = scale·c (it holds the independent coordinate instead).
    pub fn is_constant(&self) -> bool {
        match self {
            Function::Constant(_) => true,
            // One coefficient: a constant written as a polynomial.
            Function::Polynomial(c) => c.len() <= 1,
            Function::Multiplier { inner, .. } => inner.is_constant(),
            _ => false,
        }
    }

    /// True when the derivative does not depend on x (no kinematics needed).
    pub fn is_linear(&self) -> bool {
        match self {
            Function::Linear { .. } | Function::Constant(_) => true,
            Function::Polynomial(c) => c.len() <= 2,
            Function::Multiplier { inner, .. } => inner.is_linear(),
            _ => false,
        }
    }

    pub fn value(&self, x: f64) -> f64 {
        match self {
            Function::Linear { slope, intercept } => slope * x + intercept,
            Function::Constant(v) => *v,
            Function::Polynomial(c) => c.iter().fold(0.0, |acc, &ci| acc * x + ci),
            Function::PiecewiseLinear { x: xs, y } => {
                let (k, slope) = piecewise_segment(xs, y, x);
                if k == usize::MAX {
                    return if x < xs[0] { y[0] } else { y[xs.len() - 1] };
                }
                y[k] + (x - xs[k]) * slope
            }
            Function::Cubic(s) => s.value(x),
            Function::Natural(s) => s.eval(x, 0),
            Function::Multiplier { scale, inner } => scale * inner.value(x),
        }
    }

    pub fn derivative(&self, x: f64) -> f64 {
        match self {
            Function::Linear { slope, .. } => *slope,
            Function::Constant(_) => 0.0,
            Function::Polynomial(c) => {
                let n = c.len();
                let mut acc = 0.0;
                for (k, &ci) in c.iter().enumerate().take(n.saturating_sub(1)) {
                    acc = acc * x + ci * (n - 1 - k) as f64;
                }
                acc
            }
            Function::PiecewiseLinear { x: xs, y } => piecewise_segment(xs, y, x).1,
            Function::Cubic(s) => s.derivative(x),
            Function::Natural(s) => s.eval(x, 1),
            Function::Multiplier { scale, inner } => scale * inner.derivative(x),
        }
    }
}

/// SimmMacros' ROUNDOFF_ERROR and TINY_NUMBER, as OpenSim uses them.
const ROUNDOFF: f64 = 2e-13;
const TINY: f64 = 1e-7;

/// OpenSim's segment search for x inside [x_0, x_{n-1}] (n ≥ 2): at an
/// interior knot the segment it lands in decides a piecewise slope.
fn opensim_segment(xs: &[f64], x: f64) -> usize {
    let n = xs.len();
    if n == 2 {
        return 0;
    }
    let (mut i, mut j) = (0usize, n);
    loop {
        let k = (i + j) / 2;
        if x < xs[k] {
            j = k;
        } else if k + 1 < n && x > xs[k + 1] {
            i = k;
        } else {
            return k.min(n - 2);
        }
    }
}

/// (segment start, slope) of a PiecewiseLinearFunction at x; segment
/// usize::MAX at a single point. Linear extrapolation outside, end slopes at the ends.
fn piecewise_segment(xs: &[f64], y: &[f64], x: f64) -> (usize, f64) {
    let n = xs.len();
    if n == 1 {
        return (usize::MAX, 0.0);
    }
    let slope = |i: usize| (y[i + 1] - y[i]) / (xs[i + 1] - xs[i]).max(TINY);
    if x < xs[0] || (x - xs[0]).abs() <= ROUNDOFF {
        return (0, slope(0));
    }
    if x > xs[n - 1] || (x - xs[n - 1]).abs() <= ROUNDOFF {
        return (n - 2, slope(n - 2));
    }
    let k = opensim_segment(xs, x);
    (k, slope(k))
}

#[derive(Debug, Clone)]
pub struct CubicSpline {
    x: Vec<f64>,
    y: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    d: Vec<f64>,
}

impl CubicSpline {
    /// SimmSpline: Forsythe, Malcolm & Moler's `spline` (end third derivatives
    /// from the cubics through the first and last four points).
    pub fn fmm(x: Vec<f64>, y: Vec<f64>) -> CubicSpline {
        Self::solve(x, y)
    }

    fn solve(x: Vec<f64>, y: Vec<f64>) -> CubicSpline {
        let n = x.len();
        let (mut b, mut c, mut d) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        if n < 3 {
            if n == 2 {
                let s = (y[1] - y[0]) / (x[1] - x[0]);
                b = vec![s, s];
            }
            return CubicSpline { x, y, b, c, d };
        }
        let nm1 = n - 1;
        // Tridiagonal system for sigma_i = s''(x_i)/6 (FMM): b diag, d off-diag, c rhs.
        d[0] = (x[1] - x[0]).max(TINY);
        c[1] = (y[1] - y[0]) / d[0];
        for i in 1..nm1 {
            d[i] = (x[i + 1] - x[i]).max(TINY);
            b[i] = 2.0 * (d[i - 1] + d[i]);
            c[i + 1] = (y[i + 1] - y[i]) / d[i];
            c[i] = c[i + 1] - c[i];
        }
        b[0] = -d[0];
        b[nm1] = -d[n - 2];
        c[0] = 0.0;
        c[nm1] = 0.0;
        if n > 3 {
            c[0] = c[2] / (x[3] - x[1]) - c[1] / (x[2] - x[0]);
            c[nm1] = c[n - 2] / (x[nm1] - x[n - 3]) - c[n - 3] / (x[n - 2] - x[n - 4]);
            c[0] = c[0] * d[0] * d[0] / (x[3] - x[0]);
            c[nm1] = -c[nm1] * d[n - 2] * d[n - 2] / (x[nm1] - x[n - 4]);
        }
        for i in 1..n {
            let t = d[i - 1] / b[i - 1];
            b[i] -= t * d[i - 1];
            c[i] -= t * c[i - 1];
        }
        c[nm1] /= b[nm1];
        for i in (0..nm1).rev() {
            c[i] = (c[i] - d[i] * c[i + 1]) / b[i];
        }
        b[nm1] = (y[nm1] - y[n - 2]) / d[n - 2] + d[n - 2] * (c[n - 2] + 2.0 * c[nm1]);
        for i in 0..nm1 {
            b[i] = (y[i + 1] - y[i]) / d[i] - d[i] * (c[i + 1] + 2.0 * c[i]);
            d[i] = (c[i + 1] - c[i]) / d[i];
            c[i] *= 3.0;
        }
        c[nm1] *= 3.0;
        d[nm1] = d[n - 2];
        CubicSpline { x, y, b, c, d }
    }

    /// Linear extrapolation with the end slopes outside the knots, as OpenSim.
    pub fn value(&self, u: f64) -> f64 {
        let n = self.x.len();
        if n == 1 {
            return self.y[0];
        }
        if u < self.x[0] {
            return self.y[0] + (u - self.x[0]) * self.b[0];
        }
        if u > self.x[n - 1] {
            return self.y[n - 1] + (u - self.x[n - 1]) * self.b[n - 1];
        }
        if (u - self.x[0]).abs() <= ROUNDOFF {
            return self.y[0];
        }
        if (u - self.x[n - 1]).abs() <= ROUNDOFF {
            return self.y[n - 1];
        }
        let i = opensim_segment(&self.x, u);
        let dx = u - self.x[i];
        self.y[i] + dx * (self.b[i] + dx * (self.c[i] + dx * self.d[i]))
    }

    pub fn derivative(&self, u: f64) -> f64 {
        let n = self.x.len();
        if n == 1 {
            return 0.0;
        }
        if u < self.x[0] {
            return self.b[0];
        }
        if u > self.x[n - 1] {
            return self.b[n - 1];
        }
        if (u - self.x[0]).abs() <= ROUNDOFF {
            return self.b[0];
        }
        if (u - self.x[n - 1]).abs() <= ROUNDOFF {
            return self.b[n - 1];
        }
        let i = opensim_segment(&self.x, u);
        let dx = u - self.x[i];
        self.b[i] + dx * (2.0 * self.c[i] + 3.0 * dx * self.d[i])
    }
}

/// Natural interpolating spline of degree 2k−1:
/// s(x) = Σ_j a_j t^j (j < k) + Σ_i w_i |t − t_i|^(2k−1), t = (x − centre)/scale,
/// with Σ_i w_i t_i^j = 0 (j < k), so s is a polynomial of degree k−1 outside.
#[derive(Debug, Clone)]
pub struct NaturalSpline {
    t: Vec<f64>,
    w: Vec<f64>,
    a: Vec<f64>,
    k: usize,
    centre: f64,
    scale: f64,
}

impl NaturalSpline {
    pub fn new(x: Vec<f64>, y: Vec<f64>, k: usize) -> Result<NaturalSpline, String> {
        let n = x.len();
        let centre = 0.5 * (x[0] + x[n - 1]);
        let scale = (0.5 * (x[n - 1] - x[0])).max(f64::MIN_POSITIVE);
        let t: Vec<f64> = x.iter().map(|v| (v - centre) / scale).collect();
        let p = 2 * k - 1;
        let dim = n + k;
        let mut m = vec![0.0; dim * dim];
        let mut rhs = vec![0.0; dim];
        for i in 0..n {
            for j in 0..n {
                m[i * dim + j] = (t[i] - t[j]).abs().powi(p as i32);
            }
            for j in 0..k {
                m[i * dim + n + j] = t[i].powi(j as i32);
                m[(n + j) * dim + i] = t[i].powi(j as i32);
            }
            rhs[i] = y[i];
        }
        let sol = solve_dense(m, rhs, dim)
            .ok_or_else(|| "GCVSpline: the interpolation system is singular".to_string())?;
        Ok(NaturalSpline {
            t,
            w: sol[..n].to_vec(),
            a: sol[n..].to_vec(),
            k,
            centre,
            scale,
        })
    }

    /// Value (order 0) or first derivative (order 1) at x.
    fn eval(&self, x: f64, order: usize) -> f64 {
        let u = (x - self.centre) / self.scale;
        let p = (2 * self.k - 1) as i32;
        let mut s = 0.0;
        for (ti, wi) in self.t.iter().zip(&self.w) {
            let r = u - ti;
            s += wi
                * if order == 0 {
                    r.abs().powi(p)
                } else {
                    p as f64 * r.abs().powi(p - 1) * r.signum()
                };
        }
        for (j, aj) in self.a.iter().enumerate() {
            s += aj
                * if order == 0 {
                    u.powi(j as i32)
                } else if j == 0 {
                    0.0
                } else {
                    j as f64 * u.powi(j as i32 - 1)
                };
        }
        if order == 1 {
            s / self.scale
        } else {
            s
        }
    }
}

/// Gaussian elimination with partial pivoting (small systems only).
fn solve_dense(mut m: Vec<f64>, mut b: Vec<f64>, n: usize) -> Option<Vec<f64>> {
    let norm = m.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    for col in 0..n {
        let piv =
            (col..n).max_by(|&i, &j| m[i * n + col].abs().total_cmp(&m[j * n + col].abs()))?;
        if m[piv * n + col].abs() <= 1e-13 * norm {
            return None;
        }
        if piv != col {
            for j in 0..n {
                m.swap(piv * n + j, col * n + j);
            }
            b.swap(piv, col);
        }
        for i in col + 1..n {
            let f = m[i * n + col] / m[col * n + col];
            for j in col..n {
                m[i * n + j] -= f * m[col * n + j];
            }
            b[i] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        let s: f64 = (i + 1..n).map(|j| m[i * n + j] * x[j]).sum();
        x[i] = (b[i] - s) / m[i * n + i];
    }
    Some(x)
}

/// The finite numbers of child element `<t>` of a function element.
fn child_nums(node: Node, t: &str) -> Result<Vec<f64>, String> {
    let tag = node.tag_name().name();
    let text = node
        .children()
        .find(|c| c.has_tag_name(t))
        .and_then(|c| c.text())
        .ok_or_else(|| format!("{tag}: element <{t}> is missing"))?;
    text.split_whitespace()
        .map(|s| {
            parse_num(s)
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("{tag}: <{t}> value '{s}' is not a finite number"))
        })
        .collect()
}

/// The knots `<x>`, `<y>` of a spline or piecewise-linear function: equal,
/// non-zero lengths, x strictly increasing.
fn knots(node: Node) -> Result<(Vec<f64>, Vec<f64>), String> {
    let tag = node.tag_name().name();
    let (x, y) = (child_nums(node, "x")?, child_nums(node, "y")?);
    if x.len() != y.len() || x.is_empty() {
        return Err(format!(
            "{tag}: <x> has {} values and <y> {}; they must match and be non-empty",
            x.len(),
            y.len()
        ));
    }
    if x.windows(2).any(|w| !(w[1] > w[0])) {
        return Err(format!("{tag}: <x> must be strictly increasing"));
    }
    Ok((x, y))
}

/// A GCVSpline: interpolating (error variance 0), half order 1..4.
fn gcv_spline(node: Node) -> Result<Function, String> {
    let nums = |t: &str| child_nums(node, t);
    let (x, y) = knots(node)?;
    // An integer key: parsed as one, not compared as a float.
    let text = node
        .children()
        .find(|c| c.has_tag_name("half_order"))
        .and_then(|c| c.text())
        .unwrap_or("")
        .trim();
    let m: usize = match text.parse() {
        Ok(m @ 1..=4) => m,
        _ => {
            return Err(format!(
                "GCVSpline: half_order '{text}' is not 1..4 (degree 1, 3, 5, 7)"
            ))
        }
    };
    let ev = nums("error_variance").map(|v| v[0]).unwrap_or(0.0);
    // Exactly 0 is OpenSim's interpolating case (what it writes);
    // any other value is a smoothing spline.
    if ev != 0.0 {
        return Err(format!(
        "GCVSpline: error_variance {ev} (a smoothing spline) is not supported; only 0, the interpolating spline"
    ));
    }
    if x.len() < 2 * m {
        return Err(format!(
            "GCVSpline: half_order {m} needs at least {} points, has {}",
            2 * m,
            x.len()
        ));
    }
    NaturalSpline::new(x, y, m).map(Function::Natural)
}

/// An OpenSim XML number (also `Inf`, `-Infinity`, ...).
pub(crate) fn parse_num(s: &str) -> Option<f64> {
    match s.trim() {
        "Inf" | "inf" | "+Inf" | "Infinity" => Some(f64::INFINITY),
        "-Inf" | "-inf" | "-Infinity" => Some(f64::NEG_INFINITY),
        t => t.parse().ok(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(xml: &str) -> Function {
        let doc = roxmltree::Document::parse(xml).unwrap();
        Function::parse(doc.root_element()).unwrap()
    }

    const KNOTS: &str = "<x>-0.5 0 0.3 0.9 1.4 2.0</x><y>0.1 0.0 0.2 0.5 0.4 0.9</y>";

    fn all() -> Vec<(&'static str, Function)> {
        vec![
            ("linear", parse("<LinearFunction><coefficients> 2.5 -1</coefficients></LinearFunction>")),
            ("constant", parse("<Constant><value>0.3</value></Constant>")),
            ("polynomial", parse("<PolynomialFunction><coefficients>0.5 -1 2 0.25</coefficients></PolynomialFunction>")),
            ("piecewise", parse(&format!("<PiecewiseLinearFunction>{KNOTS}</PiecewiseLinearFunction>"))),
            ("simm", parse(&format!("<SimmSpline>{KNOTS}</SimmSpline>"))),
            ("natural", parse(&format!("<NaturalCubicSpline>{KNOTS}</NaturalCubicSpline>"))),
            ("gcv1", parse(&format!("<GCVSpline><half_order>1</half_order><error_variance>0</error_variance>{KNOTS}</GCVSpline>"))),
            ("gcv3", parse(&format!("<GCVSpline><half_order>2</half_order>{KNOTS}</GCVSpline>"))),
            ("gcv5", parse(&format!("<GCVSpline><half_order>3</half_order>{KNOTS}</GCVSpline>"))),
            ("multiplier", parse(&format!("<MultiplierFunction><function><SimmSpline>{KNOTS}</SimmSpline></function><scale>-1.5</scale></MultiplierFunction>"))),
        ]
    }

    #[test]
    fn derivatives_match_central_differences() {
        // Points between knots (not on them: splines are only C2/C0 there).
        let pts = [-0.7, -0.31, 0.11, 0.52, 0.77, 1.13, 1.71, 2.3];
        for (name, f) in all() {
            for &x in &pts {
                let h = 1e-6;
                let fd = (f.value(x + h) - f.value(x - h)) / (2.0 * h);
                let an = f.derivative(x);
                // Central-difference error is O(h^2 f''') plus round-off eps·|f|/h.
                let tol = 1e-7 * (1.0 + an.abs());
                assert!(
                    (fd - an).abs() <= tol,
                    "{name} at {x}: analytic {an}, FD {fd}"
                );
            }
        }
    }

    #[test]
    fn splines_interpolate_their_knots() {
        let xs = [-0.5, 0.0, 0.3, 0.9, 1.4, 2.0];
        let ys = [0.1, 0.0, 0.2, 0.5, 0.4, 0.9];
        for (name, f) in all() {
            if matches!(
                f,
                Function::Cubic(_) | Function::Natural(_) | Function::PiecewiseLinear { .. }
            ) {
                for (x, y) in xs.iter().zip(ys) {
                    assert!((f.value(*x) - y).abs() < 1e-12, "{name} at knot {x}");
                }
            }
        }
    }

    #[test]
    fn piecewise_linear_equals_gcv_degree_1_inside() {
        let f = all();
        let get = |n: &str| &f.iter().find(|(k, _)| *k == n).unwrap().1;
        for i in 0..50 {
            let x = -0.5 + 2.5 * i as f64 / 49.0;
            assert!((get("piecewise").value(x) - get("gcv1").value(x)).abs() < 1e-10);
        }
    }

    #[test]
    fn polynomial_is_highest_order_first() {
        let f =
            parse("<PolynomialFunction><coefficients>2 0 1</coefficients></PolynomialFunction>");
        assert_eq!(f.value(3.0), 19.0);
        assert_eq!(f.derivative(3.0), 12.0);
    }

    #[test]
    fn unsupported_and_bad_functions_are_errors() {
        let doc =
            roxmltree::Document::parse("<StepFunction><start_time>0</start_time></StepFunction>")
                .unwrap();
        let e = Function::parse(doc.root_element()).unwrap_err();
        assert!(
            e.contains("StepFunction") && e.contains("not supported"),
            "{e}"
        );
        let doc = roxmltree::Document::parse("<SimmSpline><x>0 1 1</x><y>0 1 2</y></SimmSpline>")
            .unwrap();
        assert!(Function::parse(doc.root_element())
            .unwrap_err()
            .contains("increasing"));
        let smoothing = format!("<GCVSpline><half_order>2</half_order><error_variance>0.1</error_variance>{KNOTS}</GCVSpline>");
        let doc = roxmltree::Document::parse(&smoothing).unwrap();
        assert!(Function::parse(doc.root_element())
            .unwrap_err()
            .contains("smoothing"));
    }
}
