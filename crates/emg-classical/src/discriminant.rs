//! Gaussian discriminants on standardised features: LDA (one covariance shared by every class)
//! and QDA (one per class), each shrunk towards its diagonal so that a short recording does
//! not make a covariance singular. Fitted on nalgebra; applied without allocating.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::error::FitError;

/// Added to every covariance's diagonal after shrinkage (as `emg_hand.classical` does).
const RIDGE: f64 = 1e-6;
/// Most features a fit takes: its covariances are `d x d` f64 (4096: 134 MB each).
pub const MAX_FEATURES: usize = 4096;
/// Added to every feature's standard deviation.
const SCALE_EPS: f64 = 1e-9;

/// Which discriminant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Classifier {
    /// Linear: class means, one pooled covariance.
    Lda,
    /// Quadratic: a mean and a covariance per class.
    Qda,
}

impl Classifier {
    /// Every kind, in the order `--classifier` lists them.
    pub const ALL: [Classifier; 2] = [Classifier::Lda, Classifier::Qda];

    /// The name files and flags use.
    pub fn name(self) -> &'static str {
        match self {
            Classifier::Lda => "lda",
            Classifier::Qda => "qda",
        }
    }

    /// The kind named `name`.
    pub fn parse(name: &str) -> Option<Classifier> {
        Classifier::ALL.into_iter().find(|c| c.name() == name)
    }

    /// Windows a class needs to be estimated.
    pub fn min_windows(self) -> usize {
        match self {
            Classifier::Lda => 1,
            Classifier::Qda => 2,
        }
    }
}

/// A fitted discriminant: the standardisation, then per-class parameters. A class without
/// windows at fit time is absent: its posterior is always 0.
#[derive(Debug, Clone, PartialEq)]
pub struct Discriminant {
    /// Feature means.
    pub mean: Vec<f64>,
    /// Feature standard deviations (plus a small constant).
    pub scale: Vec<f64>,
    /// Whether each class had windows.
    pub present: Vec<bool>,
    /// The class parameters.
    pub params: Params,
}

/// Per-class parameters, row-major.
#[derive(Debug, Clone, PartialEq)]
pub enum Params {
    /// `score_k = weight[k] . z + bias[k]`.
    Lda {
        /// `[K, d]`.
        weight: Vec<f64>,
        /// `[K]`.
        bias: Vec<f64>,
    },
    /// `score_k = -(z - mean_k)' precision_k (z - mean_k) / 2 - log_det_k / 2`.
    Qda {
        /// `[K, d]`.
        mean: Vec<f64>,
        /// `[K, d, d]`.
        precision: Vec<f64>,
        /// `[K]`.
        log_det: Vec<f64>,
    },
}

impl Discriminant {
    /// Fits `kind` to `n` feature rows (`features` is `n x d`, row-major) with their labels.
    pub fn fit(kind: Classifier, features: &[f64], d: usize, labels: &[usize], class_names: &[String], shrinkage: f64) -> Result<Discriminant, FitError> {
        let classes = class_names.len();
        if !(0.0..=1.0).contains(&shrinkage) {
            return Err(FitError::Range { field: "shrinkage", range: "in [0, 1]", value: shrinkage.to_string() });
        }
        if d > MAX_FEATURES {
            return Err(FitError::Range { field: "features per window", range: "at most 4096 (a covariance of more is gigabytes: fewer channels, or hudgins_td)", value: d.to_string() });
        }
        if d == 0 || features.len() != labels.len() * d || labels.is_empty() {
            return Err(FitError::Shape(format!("{} feature values for {} windows of {d} features", features.len(), labels.len())));
        }
        if let Some((window, &label)) = labels.iter().enumerate().find(|(_, &l)| l >= classes) {
            return Err(FitError::Label { window, label, classes });
        }
        if let Some(i) = features.iter().position(|v| !v.is_finite()) {
            return Err(FitError::NotFinite { window: i / d, feature: i % d, value: features[i] });
        }
        let n = labels.len();
        let x = DMatrix::from_row_slice(n, d, features);
        let mean: Vec<f64> = (0..d).map(|j| x.column(j).sum() / n as f64).collect();
        let scale: Vec<f64> = (0..d).map(|j| (x.column(j).iter().map(|v| (v - mean[j]).powi(2)).sum::<f64>() / n as f64).sqrt() + SCALE_EPS).collect();
        let z = DMatrix::from_fn(n, d, |i, j| (x[(i, j)] - mean[j]) / scale[j]);
        let members: Vec<Vec<usize>> = (0..classes).map(|k| (0..n).filter(|&i| labels[i] == k).collect()).collect();
        let present: Vec<bool> = members.iter().map(|m| m.len() >= kind.min_windows()).collect();
        if let Some((index, m)) = members.iter().enumerate().find(|(_, m)| !m.is_empty() && m.len() < kind.min_windows()) {
            return Err(FitError::TooFew { index, name: class_names[index].clone(), windows: m.len(), classifier: kind.name(), needed: kind.min_windows() });
        }
        let class_mean = |m: &[usize]| DVector::from_fn(d, |j, _| m.iter().map(|&i| z[(i, j)]).sum::<f64>() / m.len() as f64);
        let scatter = |m: &[usize], mu: &DVector<f64>| {
            let mut s = DMatrix::<f64>::zeros(d, d);
            for &i in m {
                let r = z.row(i).transpose() - mu;
                s.ger(1.0, &r, &r, 1.0);
            }
            s
        };
        let shrink = |s: DMatrix<f64>| {
            let diag = DMatrix::from_diagonal(&s.diagonal());
            s * (1.0 - shrinkage) + diag * shrinkage + DMatrix::identity(d, d) * RIDGE
        };
        let params = match kind {
            Classifier::Lda => {
                let mut means = DMatrix::<f64>::zeros(classes, d);
                let mut s = DMatrix::<f64>::zeros(d, d);
                for (k, m) in members.iter().enumerate().filter(|(_, m)| !m.is_empty()) {
                    let mu = class_mean(m);
                    s += scatter(m, &mu);
                    means.set_row(k, &mu.transpose());
                }
                let dof = (n - present.iter().filter(|p| **p).count()).max(1);
                let s = shrink(s / dof as f64);
                let inv = s.try_inverse().ok_or_else(|| FitError::Singular { what: "pooled".into() })?;
                let w = &means * inv;
                let bias = (0..classes).map(|k| if present[k] { -0.5 * w.row(k).dot(&means.row(k)) } else { 0.0 }).collect();
                Params::Lda { weight: row_major(&w), bias }
            }
            Classifier::Qda => {
                let (mut mean_k, mut precision, mut log_det) = (vec![0.0; classes * d], vec![0.0; classes * d * d], vec![0.0; classes]);
                for (k, m) in members.iter().enumerate().filter(|(k, _)| present[*k]) {
                    let mu = class_mean(m);
                    let s = shrink(scatter(m, &mu) / (m.len() - 1) as f64);
                    let singular = || FitError::Singular { what: format!("class {k} ({:?})", class_names[k]) };
                    let lu = s.clone().lu();
                    let det = lu.determinant();
                    if !(det.is_finite() && det > 0.0) {
                        // Positive definite by construction; a non-positive determinant is
                        // underflow: the log from the Cholesky factor instead.
                        let ch = s.clone().cholesky().ok_or_else(singular)?;
                        log_det[k] = 2.0 * ch.l().diagonal().iter().map(|v| v.ln()).sum::<f64>();
                    } else {
                        log_det[k] = det.ln();
                    }
                    let inv = lu.try_inverse().ok_or_else(singular)?;
                    mean_k[k * d..(k + 1) * d].copy_from_slice(mu.as_slice());
                    precision[k * d * d..(k + 1) * d * d].copy_from_slice(&row_major(&inv));
                }
                Params::Qda { mean: mean_k, precision, log_det }
            }
        };
        let out = Discriminant { mean, scale, present, params };
        out.check().map_err(|why| FitError::Singular { what: why })?;
        Ok(out)
    }

    /// Features per window.
    pub fn features(&self) -> usize {
        self.mean.len()
    }

    /// Classes (present or not).
    pub fn classes(&self) -> usize {
        self.present.len()
    }

    /// The kind.
    pub fn kind(&self) -> Classifier {
        match self.params {
            Params::Lda { .. } => Classifier::Lda,
            Params::Qda { .. } => Classifier::Qda,
        }
    }

    /// Shapes agree and every parameter is finite (what a file must hold, too).
    pub fn check(&self) -> Result<(), String> {
        let (d, k) = (self.features(), self.classes());
        if d == 0 || k == 0 || self.scale.len() != d {
            return Err(format!("{d} means, {} scales, {k} classes", self.scale.len()));
        }
        if !self.present.iter().any(|p| *p) {
            return Err("no class has windows".into());
        }
        let finite = |name: &str, v: &[f64], len: usize| -> Result<(), String> {
            if v.len() != len {
                return Err(format!("{name} has {} values, {len} expected", v.len()));
            }
            match v.iter().position(|x| !x.is_finite()) {
                Some(i) => Err(format!("{name}[{i}] is {}", v[i])),
                None => Ok(()),
            }
        };
        finite("mean", &self.mean, d)?;
        finite("scale", &self.scale, d)?;
        if let Some(i) = self.scale.iter().position(|s| *s <= 0.0) {
            return Err(format!("scale[{i}] is {}, not positive", self.scale[i]));
        }
        match &self.params {
            Params::Lda { weight, bias } => {
                finite("weight", weight, k * d)?;
                finite("bias", bias, k)
            }
            Params::Qda { mean, precision, log_det } => {
                finite("class means", mean, k * d)?;
                finite("precision", precision, k * d * d)?;
                finite("log_det", log_det, k)
            }
        }
    }

    /// Scores of one feature row into `scores` (`classes()` values; absent classes get
    /// `-inf`). `z` and `tmp` are scratch of `features()` values each.
    pub fn scores(&self, f: &[f64], z: &mut [f64], tmp: &mut [f64], scores: &mut [f64]) {
        let d = self.features();
        for j in 0..d {
            z[j] = (f[j] - self.mean[j]) / self.scale[j];
        }
        for (k, s) in scores.iter_mut().enumerate() {
            if !self.present[k] {
                *s = f64::NEG_INFINITY;
                continue;
            }
            *s = match &self.params {
                Params::Lda { weight, bias } => dot(&weight[k * d..(k + 1) * d], z) + bias[k],
                Params::Qda { mean, precision, log_det } => {
                    for j in 0..d {
                        tmp[j] = z[j] - mean[k * d + j];
                    }
                    let p = &precision[k * d * d..(k + 1) * d * d];
                    let mut q = 0.0;
                    for i in 0..d {
                        q += tmp[i] * dot(&p[i * d..(i + 1) * d], tmp);
                    }
                    -0.5 * (q + log_det[k])
                }
            };
        }
    }
}

/// `a . b` with four running sums (one sum waits on the previous add; four keep the FMA units
/// busy), the tail added last.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut s = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            s[l] += x[l] * y[l];
        }
    }
    (s[0] + s[1]) + (s[2] + s[3]) + tail
}

/// Posteriors from scores (equal priors): a softmax; `-inf` scores give 0.
pub fn posteriors(scores: &[f64], out: &mut [f32]) {
    let top = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let total: f64 = scores.iter().map(|s| (s - top).exp()).sum();
    for (o, s) in out.iter_mut().zip(scores) {
        *o = ((s - top).exp() / total) as f32;
    }
}

fn row_major(m: &DMatrix<f64>) -> Vec<f64> {
    m.transpose().as_slice().to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two classes around (0, 0) and (3, 3) with a little spread.
    fn two_blobs() -> (Vec<f64>, Vec<usize>) {
        let mut f = Vec::new();
        let mut y = Vec::new();
        for i in 0..40 {
            let e = ((i * 37 % 17) as f64 - 8.0) / 20.0;
            let g = ((i * 11 % 13) as f64 - 6.0) / 20.0;
            let k = i % 2;
            f.extend([3.0 * k as f64 + e, 3.0 * k as f64 + g]);
            y.push(k);
        }
        (f, y)
    }

    #[test]
    fn both_kinds_separate_two_blobs_and_give_posteriors_that_sum_to_one() {
        let (f, y) = two_blobs();
        let names = vec!["a".to_string(), "b".to_string(), "never".to_string()];
        for kind in Classifier::ALL {
            let m = Discriminant::fit(kind, &f, 2, &y, &names, 0.05).unwrap();
            assert_eq!(m.present, [true, true, false]);
            let (mut z, mut t, mut s, mut p) = ([0.0; 2], [0.0; 2], [0.0; 3], [0.0f32; 3]);
            for (i, &label) in y.iter().enumerate() {
                m.scores(&f[2 * i..2 * i + 2], &mut z, &mut t, &mut s);
                posteriors(&s, &mut p);
                assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-5 && p[2] == 0.0, "{kind:?} {p:?}");
                assert!(p[label] > 0.9, "{kind:?}: window {i} of class {label}: {p:?}");
            }
        }
    }

    #[test]
    fn bad_fits_are_refused_naming_what() {
        let (f, y) = two_blobs();
        let names = vec!["a".to_string(), "b".to_string()];
        assert!(matches!(Discriminant::fit(Classifier::Lda, &f, 2, &y, &names, 1.5), Err(FitError::Range { field: "shrinkage", .. })));
        let mut bad = y.clone();
        bad[3] = 7;
        assert!(matches!(Discriminant::fit(Classifier::Lda, &f, 2, &bad, &names, 0.1), Err(FitError::Label { window: 3, label: 7, .. })));
        let mut nan = f.clone();
        nan[5] = f64::NAN;
        assert!(matches!(Discriminant::fit(Classifier::Qda, &nan, 2, &y, &names, 0.1), Err(FitError::NotFinite { window: 2, feature: 1, .. })));
        // One window of class b: QDA cannot estimate its covariance.
        let (f1, y1) = (&f[..6], &[0usize, 1, 0][..]);
        let e = Discriminant::fit(Classifier::Qda, f1, 2, y1, &names, 0.1).unwrap_err();
        assert!(e.to_string().contains("class 1 (\"b\") has 1 windows; qda needs at least 2"), "{e}");
    }
}
