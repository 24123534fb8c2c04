//! Mutated configuration files: the generated defaults with bytes flipped, values swapped for
//! hostile ones (huge, negative, NaN, inf, wrong types, long arrays), lines dropped or
//! duplicated. `Config::parse` answers every one with a configuration or an error naming the
//! file, and whatever it accepts builds the decision stage and the boards without a panic.
//! `EMG_FUZZ_CASES` sets the count (default 3,000; `bench/fuzz.sh` runs more in release).

use emg_daemon::config::Config;
use emg_daemon::decide::Decision;
use rand::{Rng, SeedableRng};

const HOSTILE: [&str; 16] = [
    "9223372036854775807",
    "-1",
    "0",
    "1e39",
    "-1e39",
    "nan",
    "inf",
    "-inf",
    "\"junk\"",
    "{ a = 1 }",
    "[]",
    "[1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11]",
    "[\"A\", \"A\", \"A\", \"A\", \"A\"]",
    "true",
    "0x7f",
    "1e-45",
];

#[test]
fn mutated_configuration_files_are_refused_or_usable_never_a_panic() {
    let n: usize = std::env::var("EMG_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(3_000);
    let base = Config::generate();
    let lines: Vec<&str> = base.lines().collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xc0f1);
    let (mut accepted, mut refused) = (0usize, 0usize);
    for _ in 0..n {
        let mut l: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        for _ in 0..rng.gen_range(1..4) {
            let i = rng.gen_range(0..l.len());
            match rng.gen_range(0..5) {
                0 => {
                    if let Some((k, _)) = l[i].split_once(" = ") {
                        l[i] = format!("{k} = {}", HOSTILE[rng.gen_range(0..HOSTILE.len())]);
                    }
                }
                1 => {
                    l.remove(i);
                }
                2 => {
                    let dup = l[i].clone();
                    l.insert(i, dup);
                }
                3 => {
                    let mut b = l[i].clone().into_bytes();
                    if !b.is_empty() {
                        let j = rng.gen_range(0..b.len());
                        b[j] = rng.gen();
                    }
                    l[i] = String::from_utf8_lossy(&b).into_owned();
                }
                _ => {
                    if let Some((k, v)) = l[i].split_once(" = ") {
                        // A number nudged to an edge of its range.
                        if let Ok(x) = v.parse::<f64>() {
                            l[i] = format!("{k} = {}", x * [1e6, -1.0, 1e-6, 1e300][rng.gen_range(0..4)]);
                        }
                    }
                }
            }
        }
        let text = l.join("\n");
        match Config::parse(&text, "fuzz.toml") {
            Ok(c) => {
                accepted += 1;
                assert!(c.validate("fuzz.toml").is_ok(), "parse accepted what validate refuses:\n{text}");
                let _ = c.watchdog(2000.0);
                let _ = c.hal.boards();
                let _ = c.source.i2c.board();
                let _ = Decision::new(&c, &emg_cnn::PAPER_CLASSES.map(String::from));
            }
            Err(e) => {
                refused += 1;
                assert!(e.to_string().starts_with("fuzz.toml"), "errors name the file: {e}");
            }
        }
    }
    eprintln!("fuzzed {n} configuration files: {accepted} accepted, {refused} refused, 0 panics");
    assert!(accepted > 0 && refused > 0);
}
