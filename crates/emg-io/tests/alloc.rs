//! Per-sample and per-window paths allocate nothing after start-up: the simulator's `read`
//! and the windower's `push`, under a counting global allocator that counts on this test's
//! thread only (libtest's own threads allocate while a test starts).

use std::hint::black_box;

use emg_io::sim::{Schedule, SimConfig, Simulator};
use emg_io::{Source, WindowConfig, Windower};
use test_support::alloc::{count_allocations, CountingAlloc};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc::new();

#[test]
fn simulator_and_windower_allocate_nothing_per_sample() {
    for schedule in [Schedule::Paper { reps: 1, hold_s: 0.3, rest_s: 0.1 }, Schedule::Random { hold_s: (0.2, 0.4), rest_s: 0.1, count: None }] {
        let cfg = SimConfig { schedule, artefact_rate_hz: 5.0, ..SimConfig::default() };
        let mut sim = Simulator::new(cfg).unwrap();
        let mut win = Windower::new(WindowConfig { window: 200, hop: 20, decimate: 1 }, 8).unwrap();
        let (mut buf, mut labels) = (vec![0.0f32; 20 * 8], vec![None; 20]);
        // Warm up: the first chunk and window.
        for _ in 0..20 {
            sim.read(&mut buf, &mut labels).unwrap();
        }
        let (windows, allocs) = count_allocations(|| {
            let mut windows = 0;
            for _ in 0..300 {
                let Some(c) = sim.read(&mut buf, &mut labels).unwrap() else { break };
                for i in 0..c.frames {
                    if win.push(c.first_seq + i as u64, &buf[i * 8..(i + 1) * 8]).unwrap().is_some() {
                        windows += 1;
                    }
                }
            }
            windows
        });
        assert!(windows > 50);
        assert_eq!(allocs, 0, "allocations while simulating and windowing");
    }
    // The counter works: a Vec allocates.
    assert_eq!(count_allocations(|| drop(black_box(vec![1u8; 64]))).1, 1);
}
