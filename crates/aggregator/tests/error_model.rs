//! The exact post-vote error probability against a Monte Carlo run of the real voter, and the
//! table of exact vs paper values (printed with `--nocapture`).

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aggregator::{exact_error, paper_error, Confusion, FifoSize, Voter};

struct XorShift(u64);
impl XorShift {
    fn unit(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Samples class j with probability q[j].
fn sample(q: &[f64], rng: &mut XorShift) -> usize {
    let mut u = rng.unit();
    for (j, &p) in q.iter().enumerate() {
        if u < p {
            return j;
        }
        u -= p;
    }
    q.len() - 1
}

/// Independent windows through a real voter; the error rate once the FIFO is full. Windows are
/// generated in independent blocks of n (a fresh FIFO per block) so the samples are iid.
fn monte_carlo(n: usize, q: &[f64], truth: usize, trials: usize, seed: u64) -> f64 {
    let mut rng = XorShift(seed);
    let mut v = Voter::new(FifoSize::new(n).unwrap(), q.len()).unwrap();
    let mut wrong = 0usize;
    for _ in 0..trials {
        v.reset();
        let mut last = 0;
        for _ in 0..n {
            last = v.push(sample(q, &mut rng)).unwrap().class;
        }
        wrong += usize::from(last != truth);
    }
    wrong as f64 / trials as f64
}

#[test]
fn exact_value_agrees_with_monte_carlo_within_4_standard_errors() {
    let trials = 200_000;
    let mut cases: Vec<(usize, Vec<f64>, usize)> = Vec::new();
    for rho in [0.1, 0.3, 0.5] {
        for n in [1, 3, 5, 7] {
            let mut q = vec![rho / 14.0; 15];
            q[0] = 1.0 - rho;
            cases.push((n, q, 0));
        }
    }
    // A skewed confusion row: class 2 is mostly confused with class 5.
    let mut row = vec![0.01; 6];
    row[2] = 0.55;
    row[5] = 0.41;
    for n in [3, 5, 7] {
        cases.push((n, row.clone(), 2));
    }
    for (i, (n, q, truth)) in cases.into_iter().enumerate() {
        let exact = exact_error(n, &Confusion::Row { truth, row: q.clone() }).unwrap();
        let mc = monte_carlo(n, &q, truth, trials, 1000 + i as u64);
        let se = (exact * (1.0 - exact) / trials as f64).sqrt().max(1e-7);
        assert!((mc - exact).abs() <= 4.0 * se, "n {n}, q {q:?}: Monte Carlo {mc} vs exact {exact} (se {se})");
    }
}

#[test]
fn uniform_model_equals_its_row_form_and_prints_the_table() {
    println!("{:>5} {:>3} {:>14} {:>14} {:>8}", "rho", "n", "exact", "paper", "ratio");
    for rho in [0.05, 0.1, 0.2] {
        for n in [1, 3, 5, 7] {
            let exact = exact_error(n, &Confusion::Uniform { rho, classes: 15 }).unwrap();
            let mut q = vec![rho / 14.0; 15];
            q[0] = 1.0 - rho;
            let row = exact_error(n, &Confusion::Row { truth: 0, row: q }).unwrap();
            assert!((exact - row).abs() < 1e-15);
            let paper = paper_error(n, rho);
            println!("{rho:>5} {n:>3} {exact:>14.6e} {paper:>14.6e} {:>8.2}", exact / paper);
            if n == 1 {
                assert!((exact - rho).abs() < 1e-15);
            } else {
                // The paper's rho^((n+1)/2) is too optimistic for independent errors.
                assert!(exact > paper, "rho {rho} n {n}: exact {exact} <= paper {paper}");
            }
        }
    }
}
