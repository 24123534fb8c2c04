//! `cargo bench -p aggregator`: cost of one voter push (ns), n = 1..15, 15 classes, on a
//! pseudo-random stream that is right 90% of the time. A plain binary printing medians.

// A bench stops on a failed set-up: unwrap and expect say where.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Instant;

use aggregator::{FifoSize, Voter};

fn main() {
    let mut x = 0x2545_F491_4F6C_DD1Du64;
    let stream: Vec<usize> = (0..1 << 16)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            if x.is_multiple_of(10) {
                (x >> 8) as usize % 15
            } else {
                3
            }
        })
        .collect();
    println!("{:>3} {:>14}", "n", "median ns/push");
    for n in [1usize, 3, 5, 7, 9, 15] {
        let mut v = Voter::new(FifoSize::new(n).unwrap_or(FifoSize::PAPER), 15).unwrap_or_else(|e| panic!("{e}"));
        let mut samples = Vec::new();
        let mut sink = 0usize;
        for _ in 0..31 {
            let t = Instant::now();
            for &c in &stream {
                sink = sink.wrapping_add(v.push(std::hint::black_box(c)).map(|o| o.class).unwrap_or(0));
            }
            samples.push(t.elapsed().as_secs_f64() * 1e9 / stream.len() as f64);
        }
        samples.sort_by(f64::total_cmp);
        println!("{n:>3} {:>14.2}   (checksum {sink})", samples[samples.len() / 2]);
    }
}
