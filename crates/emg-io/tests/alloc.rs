//! Per-sample and per-window paths allocate nothing after start-up: the simulator's `read`
//! and the windower's `push`, under a counting global allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use emg_io::sim::{Schedule, SimConfig, Simulator};
use emg_io::{Source, WindowConfig, Windower};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
        let before = ALLOCS.load(Ordering::SeqCst);
        let mut windows = 0;
        for _ in 0..300 {
            let Some(c) = sim.read(&mut buf, &mut labels).unwrap() else { break };
            for i in 0..c.frames {
                if win.push(c.first_seq + i as u64, &buf[i * 8..(i + 1) * 8]).unwrap().is_some() {
                    windows += 1;
                }
            }
        }
        let after = ALLOCS.load(Ordering::SeqCst);
        assert!(windows > 50);
        assert_eq!(after - before, 0, "allocations while simulating and windowing");
    }
}
