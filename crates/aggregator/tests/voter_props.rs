//! Property tests of the voter: the paper's rule, checked against a naive oracle and the
//! guarantees a user relies on.

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aggregator::{FifoSize, VoteSource, Voter};
use proptest::prelude::*;

/// The rule written the slow, obvious way: count the last n pushed classes.
fn oracle(history: &[usize], n: usize) -> (usize, VoteSource) {
    let window = &history[history.len().saturating_sub(n)..];
    let latest = *window.last().unwrap();
    for &c in window {
        if window.iter().filter(|&&x| x == c).count() > n / 2 {
            return (c, VoteSource::Majority);
        }
    }
    (latest, VoteSource::Latest)
}

fn arb_size() -> impl Strategy<Value = FifoSize> {
    (0usize..8).prop_map(|k| FifoSize::new(2 * k + 1).unwrap())
}

prop_compose! {
    fn arb_stream()(classes in 1usize..16)(classes in Just(classes), stream in prop::collection::vec(0..classes, 1..200)) -> (usize, Vec<usize>) {
        (classes, stream)
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn equals_the_naive_oracle(size in arb_size(), (classes, stream) in arb_stream()) {
        let mut v = Voter::new(size, classes).unwrap();
        for i in 0..stream.len() {
            let o = v.push(stream[i]).unwrap();
            prop_assert_eq!((o.class, o.source), oracle(&stream[..=i], size.get()), "after {} pushes", i + 1);
        }
    }

    #[test]
    fn output_is_one_of_the_last_n_pushed(size in arb_size(), (classes, stream) in arb_stream()) {
        let mut v = Voter::new(size, classes).unwrap();
        for i in 0..stream.len() {
            let o = v.push(stream[i]).unwrap();
            let window = &stream[(i + 1).saturating_sub(size.get())..=i];
            prop_assert!(window.contains(&o.class));
        }
    }

    #[test]
    fn majority_class_is_the_output_else_the_latest(size in arb_size(), (classes, stream) in arb_stream()) {
        let mut v = Voter::new(size, classes).unwrap();
        let n = size.get();
        for i in 0..stream.len() {
            let o = v.push(stream[i]).unwrap();
            let window = &stream[(i + 1).saturating_sub(n)..=i];
            match (0..classes).find(|c| window.iter().filter(|&&x| x == *c).count() > n / 2) {
                Some(m) => prop_assert_eq!((o.class, o.source), (m, VoteSource::Majority)),
                None => prop_assert_eq!((o.class, o.source), (stream[i], VoteSource::Latest)),
            }
        }
    }

    #[test]
    fn n1_is_the_identity((classes, stream) in arb_stream()) {
        let mut v = Voter::new(FifoSize::new(1).unwrap(), classes).unwrap();
        for &c in &stream {
            prop_assert_eq!(v.push(c).unwrap().class, c);
        }
    }

    #[test]
    fn constant_stream_gives_constant_output(size in arb_size(), classes in 1usize..16, c in 0usize..16, len in 1usize..50) {
        let c = c % classes;
        let mut v = Voter::new(size, classes).unwrap();
        for _ in 0..len {
            prop_assert_eq!(v.push(c).unwrap().class, c);
        }
    }

    /// After the fill: if at most (n-1)/2 of the last n predictions are wrong, the output is
    /// the true class.
    #[test]
    fn few_errors_are_voted_away(size in arb_size(), classes in 2usize..16, truth in 0usize..16,
                                 noise in prop::collection::vec((any::<bool>(), 0usize..16), 1..120)) {
        let truth = truth % classes;
        let n = size.get();
        let stream: Vec<usize> = noise.iter().map(|&(wrong, c)| if wrong { c % classes } else { truth }).collect();
        let mut v = Voter::new(size, classes).unwrap();
        for i in 0..stream.len() {
            let o = v.push(stream[i]).unwrap();
            if i + 1 >= n {
                let wrong = stream[i + 1 - n..=i].iter().filter(|&&c| c != truth).count();
                if wrong <= (n - 1) / 2 {
                    prop_assert_eq!(o.class, truth);
                }
            }
        }
    }

    /// After a clean switch from a to b the output becomes b within (n+1)/2 pushes and is never
    /// a third class.
    #[test]
    fn clean_switch(size in arb_size(), classes in 2usize..16, a in 0usize..16, b in 0usize..16, before in 0usize..30, after in 1usize..30) {
        let (a, b) = (a % classes, b % classes);
        prop_assume!(a != b);
        let n = size.get();
        let mut v = Voter::new(size, classes).unwrap();
        for _ in 0..before {
            v.push(a).unwrap();
        }
        for k in 1..=after {
            let o = v.push(b).unwrap();
            prop_assert!(o.class == a || o.class == b, "third class {}", o.class);
            if k > n / 2 {
                prop_assert_eq!(o.class, b, "not b after {} pushes of b (n = {})", k, n);
            }
        }
    }

    #[test]
    fn out_of_range_is_refused_and_changes_nothing(size in arb_size(), (classes, stream) in arb_stream(), bad in 0usize..100) {
        let mut v = Voter::new(size, classes).unwrap();
        for &c in &stream {
            v.push(c).unwrap();
        }
        let before = v.current();
        prop_assert!(v.push(classes + bad).is_err());
        prop_assert_eq!(v.current(), before);
    }
}
