//! What the voter does to independent classifier errors: the exact post-vote error probability.
//!
//! The paper (section II) states that with a per-window misclassification probability rho and
//! FIFO size n, the post-vote misclassification probability is rho^((n+1)/2). That is the
//! probability that one *particular* set of (n+1)/2 windows is wrong. The exact value, for
//! independent windows and a full FIFO, is:
//!
//! P(correct) = P(the true class t holds a majority) + P(no class holds a majority and the
//! latest window is t),
//!
//! and since at most one class can hold more than n/2 of n slots, the majority events of
//! different classes are disjoint, so with m = (n+1)/2 and q_j the probability of predicting j:
//!
//! - P(t majority) = P(Bin(n, q_t) >= m);
//! - P(no majority, latest = t) = q_t * (1 - P(1 + Bin(n-1, q_t) >= m) - sum_{w != t} P(Bin(n-1, q_w) >= m)).
//!
//! Where the paper is off: it leaves out the C(n, m) ways of placing m errors among n windows,
//! and the fallback to the latest class when no class has a majority (which hurts: a wrong
//! latest window wins whenever the true class has fewer than m votes, even if the wrong votes
//! are spread over several classes). Spreading errors over several classes helps (they rarely
//! form a wrong majority), but the fallback hands the decision to the latest window anyway, so
//! the net effect is that the paper is too optimistic: with 15 classes and uniform confusion,
//! exact / paper = 1.96 (n = 3), 5.25 (n = 5) and 15.9 (n = 7) at rho = 0.1 (the table is
//! printed by `cargo test -p aggregator --test error_model -- --nocapture`). For n = 1 both
//! agree (rho).

/// How a wrong prediction is distributed for a given true class.
#[derive(Debug, Clone, PartialEq)]
pub enum Confusion {
    /// Right with probability 1 - rho, otherwise uniform over the other `classes - 1` classes.
    Uniform {
        /// Per-window error probability.
        rho: f64,
        /// Number of classes (>= 2).
        classes: usize,
    },
    /// Row `t` of a confusion matrix: `row[j]` = P(predict j | truth t); sums to 1.
    Row {
        /// The true class.
        truth: usize,
        /// Prediction probabilities.
        row: Vec<f64>,
    },
}

/// A confusion model that is not a probability distribution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfusionError {
    /// rho outside [0, 1].
    #[error("rho must be in [0, 1], found {0}")]
    Rho(f64),
    /// Fewer than 2 classes.
    #[error("a confusion model needs >= 2 classes, found {0}")]
    Classes(usize),
    /// A negative or non-finite entry, or a row that does not sum to 1.
    #[error("confusion row: {0}")]
    Row(String),
}

impl Confusion {
    /// (probabilities of predicting each class, index of the true class).
    fn distribution(&self) -> Result<(Vec<f64>, usize), ConfusionError> {
        match self {
            Confusion::Uniform { rho, classes } => {
                if !(0.0..=1.0).contains(rho) {
                    return Err(ConfusionError::Rho(*rho));
                }
                if *classes < 2 {
                    return Err(ConfusionError::Classes(*classes));
                }
                let mut q = vec![rho / (*classes - 1) as f64; *classes];
                q[0] = 1.0 - rho;
                Ok((q, 0))
            }
            Confusion::Row { truth, row } => {
                if row.len() < 2 {
                    return Err(ConfusionError::Classes(row.len()));
                }
                if *truth >= row.len() {
                    return Err(ConfusionError::Row(format!("true class {truth} is out of range for {} classes", row.len())));
                }
                if let Some((j, v)) = row.iter().enumerate().find(|(_, v)| !(v.is_finite() && **v >= 0.0)) {
                    return Err(ConfusionError::Row(format!("entry {j} is {v}, not a probability")));
                }
                let sum: f64 = row.iter().sum();
                if (sum - 1.0).abs() > 1e-9 {
                    return Err(ConfusionError::Row(format!("entries sum to {sum}, expected 1")));
                }
                Ok((row.clone(), *truth))
            }
        }
    }
}

/// P(X >= k) for X ~ Bin(n, p), summed exactly term by term.
fn binom_tail(n: usize, p: f64, k: usize) -> f64 {
    if k == 0 {
        return 1.0;
    }
    if k > n {
        return 0.0;
    }
    (k..=n).map(|i| choose(n, i) * p.powi(i as i32) * (1.0 - p).powi((n - i) as i32)).sum()
}

fn choose(n: usize, k: usize) -> f64 {
    (0..k).fold(1.0, |acc, i| acc * (n - i) as f64 / (i + 1) as f64)
}

/// Exact post-vote misclassification probability of a full FIFO of size `n` (odd) over
/// independent windows, including the "no majority -> latest" fallback.
pub fn exact_error(n: usize, confusion: &Confusion) -> Result<f64, ConfusionError> {
    let (q, t) = confusion.distribution()?;
    let m = n / 2 + 1;
    let p_true_majority = binom_tail(n, q[t], m);
    let given_latest_true: f64 = q.iter().enumerate().map(|(j, &qj)| if j == t { binom_tail(n - 1, qj, m - 1) } else { binom_tail(n - 1, qj, m) }).sum();
    let p_correct = p_true_majority + q[t] * (1.0 - given_latest_true);
    Ok((1.0 - p_correct).clamp(0.0, 1.0))
}

/// The paper's claim, rho^((n+1)/2).
pub fn paper_error(n: usize, rho: f64) -> f64 {
    rho.powi((n / 2 + 1) as i32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn n1_is_rho_and_n3_by_hand() {
        let c = Confusion::Uniform { rho: 0.1, classes: 15 };
        assert!((exact_error(1, &c).unwrap() - 0.1).abs() < 1e-15);
        // n = 3, by hand: correct if >= 2 of 3 right (0.972), or exactly the latest right and
        // the other two wrong but different from each other: 0.9 * (0.01 - 14 * (0.1 / 14)^2).
        let by_hand = 1.0 - (0.972 + 0.9 * (0.01 - 14.0 * (0.1f64 / 14.0).powi(2)));
        assert!((exact_error(3, &c).unwrap() - by_hand).abs() < 1e-15);
        assert!((paper_error(3, 0.1) - 0.01).abs() < 1e-15);
    }

    #[test]
    fn two_classes_have_no_fallback() {
        // With 2 classes and odd n a majority always exists: the error is P(Bin(n, rho) >= m).
        let c = Confusion::Uniform { rho: 0.2, classes: 2 };
        let p = exact_error(5, &c).unwrap();
        assert!((p - binom_tail(5, 0.2, 3)).abs() < 1e-15);
    }

    #[test]
    fn rejects_non_distributions() {
        assert!(exact_error(3, &Confusion::Uniform { rho: 1.5, classes: 15 }).is_err());
        assert!(exact_error(3, &Confusion::Row { truth: 0, row: vec![0.5, 0.6] }).is_err());
        assert!(exact_error(3, &Confusion::Row { truth: 2, row: vec![0.5, 0.5] }).is_err());
        assert!(exact_error(3, &Confusion::Row { truth: 0, row: vec![f64::NAN, 1.0] }).is_err());
    }
}
