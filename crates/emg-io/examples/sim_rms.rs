//! Prints what the simulator's gestures look like: per-channel RMS (uV) per gesture during the
//! hold, for one subject, and the same for a second subject.
//!
//! `cargo run --release -p emg-io --example sim_rms [subject_seed ...]`

use emg_io::sim::{Schedule, SimConfig, Simulator, GESTURES};
use emg_io::Source;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // The simulator's gestures are the paper's Table VI, in the shipped model's order.
    let names = emg_cnn::ModelSpec::table1().class_names;
    let seeds: Vec<u64> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let seeds = if seeds.is_empty() { vec![1, 2] } else { seeds };
    for subject in seeds {
        let cfg = SimConfig { subject_seed: subject, schedule: Schedule::Paper { reps: 1, hold_s: 4.0, rest_s: 2.0 }, ..SimConfig::default() };
        let mut sim = Simulator::new(cfg)?;
        let c = sim.info().channels;
        let mut sums = vec![vec![0.0f64; c]; GESTURES + 1];
        let mut counts = [0usize; GESTURES + 1];
        let (mut buf, mut labels) = (vec![0.0f32; 200 * c], vec![None; 200]);
        while let Some(ch) = sim.read(&mut buf, &mut labels)? {
            for i in 0..ch.frames {
                let k = labels[i].map_or(GESTURES, |g| g as usize);
                counts[k] += 1;
                for (s, &x) in sums[k].iter_mut().zip(&buf[i * c..(i + 1) * c]) {
                    *s += (x as f64).powi(2);
                }
            }
        }
        println!("subject {subject}: RMS per electrode, uV");
        print!("{:<20}", "gesture");
        for e in 0..c {
            print!("{:>7}", format!("e{e}"));
        }
        println!();
        for k in 0..=GESTURES {
            print!("{:<20}", if k < GESTURES { names[k].as_str() } else { "(rest)" });
            for s in &sums[k] {
                print!("{:>7.0}", (s / counts[k].max(1) as f64).sqrt() * 1000.0);
            }
            println!();
        }
        println!();
    }
    Ok(())
}
