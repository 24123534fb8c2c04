//! `cargo bench -p emg-cnn`: Table I per-window latency (median and p99) and GFLOP/s at batch 1
//! and 16, on 1 and 2 threads, for every kernel / precision this machine runs, side by side in
//! one run; where the time goes per layer at batch 1; and a cold-cache figure (a 256 MiB buffer
//! swept between windows). A plain binary printing medians (machines here are shared and
//! noisy: compare rows of one run, not runs). `EMG_BENCH_ITERS` sets the batch-1 iterations.
//!
//! Last, a roofline per layer: this core's measured peaks (f32 FMA, `vdpbf16ps`, `vpdpbusd`, AMX
//! `tdpbf16ps`, all from registers; memory read bandwidth over 256 MiB), the bound each layer
//! can reach on each path (the compute peak, or its weights' bytes at the measured bandwidth,
//! whichever is lower), and the fraction of that bound the layer reached.

// A bench stops on a failed set-up: unwrap and expect say where.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};

use emg_cnn::{Kernel, Model, ModelSpec, Precision, Session, SessionConfig};

fn pct(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[(((v.len() as f64) * q).ceil() as usize).clamp(1, v.len()) - 1]
}

fn paths() -> Vec<(Kernel, Precision)> {
    let mut p = Vec::new();
    for k in Kernel::available() {
        if k.computes(Precision::F32) {
            p.push((k, Precision::F32));
        }
    }
    for precision in [Precision::Bf16, Precision::Int8] {
        for k in Kernel::available() {
            if k.computes(precision) {
                p.push((k, precision));
            }
        }
    }
    p
}

fn main() {
    let spec = ModelSpec::table1();
    let flops = spec.flops().unwrap_or(0) as f64;
    let model = Arc::new(Model::random(spec, 1).unwrap_or_else(|e| panic!("{e}")));
    let n = model.window_len();
    let iters1: usize = std::env::var("EMG_BENCH_ITERS").ok().and_then(|v| v.parse().ok()).unwrap_or(200);
    println!("Table I, {:.4} GFLOP per window; kernels here: {:?}", flops / 1e9, Kernel::available());
    println!("{:>7} {:>5} {:>7} {:>5} {:>10} {:>10} {:>9}", "kernel", "prec", "threads", "batch", "median ms", "p99 ms", "GFLOP/s");
    for threads in [1usize, 2] {
        for batch in [1usize, 16] {
            for (kernel, precision) in paths() {
                let cfg = SessionConfig { threads, max_batch: batch, kernel, precision };
                let mut s = Session::try_new(Arc::clone(&model), cfg).unwrap_or_else(|e| panic!("{e}"));
                let input: Vec<f32> = (0..n * batch).map(|i| ((i * 7919) % 2003) as f32 / 2003.0 - 0.5).collect();
                let mut out = vec![0.0f32; 15 * batch];
                let iters = if batch == 1 { iters1 } else { (iters1 / 10).max(5) };
                for _ in 0..iters / 10 + 1 {
                    s.run(&input, batch, &mut out).unwrap_or_else(|e| panic!("{e}"));
                }
                let mut ms: Vec<f64> = (0..iters)
                    .map(|_| {
                        let t = Instant::now();
                        s.run(&input, batch, &mut out).unwrap_or_else(|e| panic!("{e}"));
                        t.elapsed().as_secs_f64() * 1e3 / batch as f64
                    })
                    .collect();
                let (m, p99) = (pct(&mut ms, 0.5), pct(&mut ms, 0.99));
                println!("{:>7} {:>5} {threads:>7} {batch:>5} {m:>10.3} {p99:>10.3} {:>9.1}", kernel.to_string(), format!("{precision:?}").to_lowercase(), flops / (m * 1e-3) / 1e9);
            }
        }
    }
    // Cold cache: every window after a sweep over 256 MiB (weights and activations evicted).
    let mut sweep = vec![1u8; 256 << 20];
    println!("cold cache (256 MiB swept between windows), batch 1:");
    for threads in [1usize, 2] {
        for (kernel, precision) in paths() {
            let cfg = SessionConfig { threads, max_batch: 1, kernel, precision };
            let mut s = Session::try_new(Arc::clone(&model), cfg).unwrap_or_else(|e| panic!("{e}"));
            let input = vec![0.1f32; n];
            let mut out = vec![0.0f32; 15];
            let mut ms = Vec::new();
            for it in 0..30u8 {
                for v in sweep.iter_mut().step_by(64) {
                    *v = v.wrapping_add(it);
                }
                black_box(&sweep);
                let t = Instant::now();
                s.run(&input, 1, &mut out).unwrap_or_else(|e| panic!("{e}"));
                ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
            let (m, p99) = (pct(&mut ms, 0.5), pct(&mut ms, 0.99));
            println!("  {kernel:>7} {:>5} {threads} thread(s): median {m:.3} ms, p99 {p99:.3} ms", format!("{precision:?}").to_lowercase());
        }
    }
    let plan: Vec<_> = model.plan().iter().filter(|p| p.param_count() > 0).cloned().collect();
    // The layers int8 quantizes (the crate docs' rule: a ReLU convolution's output as input,
    // at least 32 output rows).
    let int8: Vec<bool> = plan
        .iter()
        .enumerate()
        .map(|(i, p)| match (p, i.checked_sub(1).map(|j| &plan[j])) {
            (emg_cnn::LayerPlan::Conv(c), Some(emg_cnn::LayerPlan::Conv(prev))) => prev.activation == emg_cnn::Activation::Relu && c.out_time >= 32,
            _ => false,
        })
        .collect();
    let peaks = roofline::Peaks::measure();
    println!("{}", peaks.describe());
    for threads in [1usize, 2] {
        println!(
            "per layer, batch 1, {threads} thread(s): median ms (GFLOP/s{})",
            if threads == 1 { ", % of the roofline bound: the compute peak, or the weights read from memory at the measured bandwidth; above 100 %: they came from the cache" } else { "" }
        );
        let mut rows: Vec<String> = plan.iter().enumerate().map(|(i, _)| format!("  step {i}:")).collect();
        for (kernel, precision) in paths() {
            let cfg = SessionConfig { threads, max_batch: 1, kernel, precision };
            let mut s = Session::try_new(Arc::clone(&model), cfg).unwrap_or_else(|e| panic!("{e}"));
            let input = vec![0.1f32; n];
            let mut out = vec![0.0f32; 15];
            let steps = s.num_steps();
            let mut t = vec![Duration::ZERO; steps];
            let mut per_step: Vec<Vec<f64>> = vec![Vec::new(); steps];
            for _ in 0..iters1.max(10) / 2 {
                s.run_timed(&input, 1, &mut out, &mut t).unwrap_or_else(|e| panic!("{e}"));
                for (acc, d) in per_step.iter_mut().zip(&t) {
                    acc.push(d.as_secs_f64() * 1e3);
                }
            }
            for (((row, acc), p), &q) in rows.iter_mut().zip(per_step.iter_mut()).zip(&plan).zip(&int8) {
                let f = match p {
                    emg_cnn::LayerPlan::Conv(c) => 2.0 * (c.out_time * c.kernel * c.in_channels * c.filters) as f64,
                    emg_cnn::LayerPlan::Dense(d) => 2.0 * (d.inputs * d.units) as f64,
                    _ => 0.0,
                };
                let m = pct(acc, 0.5);
                let gflops = f / (m * 1e-3) / 1e9;
                let bound = if threads == 1 { peaks.bound(kernel, precision, q, f, p.param_count()) } else { None };
                row.push_str(&format!(
                    "  {kernel}/{}: {m:.3} ({gflops:.0}{})",
                    format!("{precision:?}").to_lowercase(),
                    bound.map_or(String::new(), |(b, what)| format!(", {:.0} % of {b:.0} {what}", 100.0 * gflops / b))
                ));
            }
        }
        for r in rows {
            println!("{r}");
        }
    }
}

/// This core's measured peaks, for the per-layer roofline.
mod roofline {
    use std::hint::black_box;
    use std::time::Instant;

    use emg_cnn::{Kernel, Precision};

    pub struct Peaks {
        /// f32 FMA, GFLOP/s (AVX-512F), if present.
        fma: Option<f64>,
        /// f32 FMA on 256-bit registers, GFLOP/s (AVX2 + FMA), if present.
        fma256: Option<f64>,
        /// `vdpbf16ps`, GFLOP/s, if present.
        dpbf16: Option<f64>,
        /// AMX `tdpbf16ps`, GFLOP/s, if usable.
        amx: Option<f64>,
        /// AVX512_VNNI `vpdpbusd`, G int8 operations/s (two per multiply-add), if present.
        dpbusd: Option<f64>,
        /// AVX2 `vpmaddwd` + `vpaddd` (the AVX2 int8 kernel's pair), G operations/s, if present.
        maddwd: Option<f64>,
        /// Single-core read bandwidth from memory, GB/s.
        read_gbs: f64,
    }

    impl Peaks {
        pub fn measure() -> Peaks {
            #[cfg(target_arch = "x86_64")]
            {
                let fma = std::is_x86_feature_detected!("avx512f").then(|| best(|| unsafe { x86::fma() }));
                let fma256 = Kernel::Avx2F32.is_supported().then(|| best(|| unsafe { x86::fma256() }));
                let dpbf16 = Kernel::Avx512Bf16.is_supported().then(|| best(|| unsafe { x86::dpbf16() }));
                // The engine asked Linux for the tile state when its AMX session was built.
                let amx = Kernel::AmxBf16.is_supported().then(|| best(|| unsafe { x86::amx() }));
                let dpbusd = Kernel::Avx512Vnni.is_supported().then(|| best(|| unsafe { x86::dpbusd() }));
                let maddwd = Kernel::Avx2Int8.is_supported().then(|| best(|| unsafe { x86::maddwd() }));
                Peaks { fma, fma256, dpbf16, amx, dpbusd, maddwd, read_gbs: read_bandwidth() }
            }
            #[cfg(not(target_arch = "x86_64"))]
            {
                Peaks { fma: None, fma256: None, dpbf16: None, amx: None, dpbusd: None, maddwd: None, read_gbs: read_bandwidth() }
            }
        }

        pub fn describe(&self) -> String {
            let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.0}"));
            format!(
                "measured peaks on one core: f32 FMA {} GFLOP/s (AVX-512), {} GFLOP/s (AVX2), vdpbf16ps {} GFLOP/s, AMX tdpbf16ps {} GFLOP/s, vpdpbusd {} GOP/s, vpmaddwd + vpaddd {} GOP/s (from registers); read from memory {:.1} GB/s",
                f(self.fma),
                f(self.fma256),
                f(self.dpbf16),
                f(self.amx),
                f(self.dpbusd),
                f(self.maddwd),
                self.read_gbs
            )
        }

        /// The roofline bound (GFLOP/s) of a layer of `flops` and `params` weights on a path
        /// (`int8`: the layer is one the int8 precision quantizes), and what bounds it; `None`
        /// where no peak applies (faer, or an unmeasured unit).
        pub fn bound(&self, kernel: Kernel, precision: Precision, int8: bool, flops: f64, params: usize) -> Option<(f64, &'static str)> {
            let (compute, bytes_per) = match (kernel, precision) {
                (Kernel::AmxBf16, _) => (self.amx?, 2.0),
                (Kernel::Avx512Bf16, _) => (self.dpbf16?, 2.0),
                (Kernel::Avx512Vnni, _) if int8 => (self.dpbusd?, 1.0),
                // The int8 precision's other layers: the AVX-512F kernel with bf16 weights.
                (Kernel::Avx512Vnni, _) => (self.fma?, 2.0),
                (Kernel::Avx2Int8, _) if int8 => (self.maddwd?, 1.0),
                (Kernel::Avx2Int8, _) => (self.fma256?, 2.0),
                (Kernel::Avx512F32, p) => (self.fma?, if p == Precision::F32 { 4.0 } else { 2.0 }),
                (Kernel::Avx2F32, p) => (self.fma256?, if p == Precision::F32 { 4.0 } else { 2.0 }),
                _ => return None,
            };
            let bytes = params as f64 * bytes_per;
            let stream = flops / (bytes / (self.read_gbs * 1e9)) / 1e9;
            Some(if stream < compute { (stream, "weights") } else { (compute, "compute") })
        }
    }

    /// Best of five runs of `f` (GFLOP/s): a noisy machine only ever slows a run down.
    fn best(f: impl Fn() -> f64) -> f64 {
        (0..5).map(|_| f()).fold(0.0, f64::max)
    }

    fn read_bandwidth() -> f64 {
        let buf = vec![1u64; 32 << 20]; // 256 MiB
        let mut best = 0.0f64;
        for _ in 0..3 {
            let t = Instant::now();
            let s: u64 = buf.chunks_exact(8).map(|c| c[0] ^ c[7]).fold(0, u64::wrapping_add);
            black_box(s);
            best = best.max((buf.len() * 8) as f64 / t.elapsed().as_secs_f64() / 1e9);
        }
        best
    }

    #[cfg(target_arch = "x86_64")]
    mod x86 {
        use core::arch::asm;
        use core::arch::x86_64::*;
        use std::time::Instant;

        const N: usize = 200_000;

        #[target_feature(enable = "avx512f")]
        pub unsafe fn fma() -> f64 {
            let mut c = [_mm512_setzero_ps(); 24];
            let (a, b) = (_mm512_set1_ps(1.0001), _mm512_set1_ps(0.9999));
            let t = Instant::now();
            for _ in 0..N {
                for v in c.iter_mut() {
                    *v = _mm512_fmadd_ps(*v, a, b);
                }
            }
            let s = c.iter().fold(_mm512_setzero_ps(), |s, v| _mm512_add_ps(s, *v));
            std::hint::black_box(_mm512_reduce_add_ps(s));
            (N * 24 * 32) as f64 / t.elapsed().as_secs_f64() / 1e9
        }

        /// GFLOP/s of 256-bit FMAs from registers (12 independent chains: enough to cover the
        /// latency on two FMA pipes).
        #[target_feature(enable = "avx2,fma")]
        pub unsafe fn fma256() -> f64 {
            let mut c = [_mm256_setzero_ps(); 12];
            let (a, b) = (_mm256_set1_ps(1.0001), _mm256_set1_ps(0.9999));
            let t = Instant::now();
            for _ in 0..N {
                for v in c.iter_mut() {
                    *v = _mm256_fmadd_ps(*v, a, b);
                }
            }
            let s = c.iter().fold(_mm256_setzero_ps(), |s, v| _mm256_add_ps(s, *v));
            let mut lanes = [0.0f32; 8];
            // SAFETY: eight floats.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), s) };
            std::hint::black_box(lanes);
            (N * 12 * 16) as f64 / t.elapsed().as_secs_f64() / 1e9
        }

        #[target_feature(enable = "avx512f,avx512bf16")]
        pub unsafe fn dpbf16() -> f64 {
            let mut c = [_mm512_setzero_ps(); 24];
            // SAFETY: same-size bit casts.
            let (a, b): (__m512bh, __m512bh) =
                unsafe { (core::mem::transmute::<__m512i, __m512bh>(_mm512_set1_epi32(0x3f80_3f80)), core::mem::transmute::<__m512i, __m512bh>(_mm512_set1_epi32(0x3f80_3f80))) };
            let t = Instant::now();
            for _ in 0..N / 4 {
                for v in c.iter_mut() {
                    *v = _mm512_dpbf16_ps(*v, a, b);
                }
            }
            let s = c.iter().fold(_mm512_setzero_ps(), |s, v| _mm512_add_ps(s, *v));
            std::hint::black_box(_mm512_reduce_add_ps(s));
            (N / 4 * 24 * 64) as f64 / t.elapsed().as_secs_f64() / 1e9
        }

        /// G int8 operations/s of `vpdpbusd` (64 multiply-adds each), from registers.
        #[target_feature(enable = "avx512f,avx512vnni")]
        pub unsafe fn dpbusd() -> f64 {
            let mut c = [_mm512_setzero_si512(); 24];
            let (a, b) = (_mm512_set1_epi32(0x0102_0304), _mm512_set1_epi32(0x0506_0708));
            let t = Instant::now();
            for _ in 0..N / 4 {
                for v in c.iter_mut() {
                    *v = _mm512_dpbusd_epi32(*v, a, b);
                }
            }
            let s = c.iter().fold(_mm512_setzero_si512(), |s, v| _mm512_add_epi32(s, *v));
            std::hint::black_box(_mm512_reduce_add_epi32(s));
            (N / 4 * 24 * 128) as f64 / t.elapsed().as_secs_f64() / 1e9
        }

        /// G int8 operations/s of `vpmaddwd` (16 multiply-adds) each followed by its `vpaddd`
        /// into one of 12 accumulators, from registers: the AVX2 int8 kernel's inner pair (in
        /// `asm!`, so that the compiler cannot fold the identical products).
        #[target_feature(enable = "avx2")]
        pub unsafe fn maddwd() -> f64 {
            let (a, b) = (_mm256_set1_epi32(0x0001_0002), _mm256_set1_epi32(0x0003_0004));
            let mut c = [_mm256_setzero_si256(); 12];
            let t = Instant::now();
            // SAFETY: register-only arithmetic; AVX2 is enabled for this function.
            unsafe {
                asm!(
                    "2:",
                    "vpmaddwd {t}, {a}, {b}", "vpaddd {c0}, {c0}, {t}",
                    "vpmaddwd {t}, {a}, {b}", "vpaddd {c1}, {c1}, {t}",
                    "vpmaddwd {t}, {a}, {b}", "vpaddd {c2}, {c2}, {t}",
                    "vpmaddwd {t}, {a}, {b}", "vpaddd {c3}, {c3}, {t}",
                    "vpmaddwd {t}, {a}, {b}", "vpaddd {c4}, {c4}, {t}",
                    "vpmaddwd {t}, {a}, {b}", "vpaddd {c5}, {c5}, {t}",
                    "vpmaddwd {t}, {a}, {b}", "vpaddd {c6}, {c6}, {t}",
                    "vpmaddwd {t}, {a}, {b}", "vpaddd {c7}, {c7}, {t}",
                    "vpmaddwd {t}, {a}, {b}", "vpaddd {c8}, {c8}, {t}",
                    "vpmaddwd {t}, {a}, {b}", "vpaddd {c9}, {c9}, {t}",
                    "vpmaddwd {t}, {a}, {b}", "vpaddd {c10}, {c10}, {t}",
                    "vpmaddwd {t}, {a}, {b}", "vpaddd {c11}, {c11}, {t}",
                    "dec {n}",
                    "jnz 2b",
                    n = inout(reg) N => _,
                    a = in(ymm_reg) a, b = in(ymm_reg) b, t = out(ymm_reg) _,
                    c0 = inout(ymm_reg) c[0], c1 = inout(ymm_reg) c[1], c2 = inout(ymm_reg) c[2], c3 = inout(ymm_reg) c[3],
                    c4 = inout(ymm_reg) c[4], c5 = inout(ymm_reg) c[5], c6 = inout(ymm_reg) c[6], c7 = inout(ymm_reg) c[7],
                    c8 = inout(ymm_reg) c[8], c9 = inout(ymm_reg) c[9], c10 = inout(ymm_reg) c[10], c11 = inout(ymm_reg) c[11],
                    options(nomem, nostack),
                );
            }
            std::hint::black_box(c);
            (N * 12 * 32) as f64 / t.elapsed().as_secs_f64() / 1e9
        }

        #[repr(C, align(64))]
        struct Cfg([u8; 64]);

        /// Four independent 16 x 16 accumulators, each `tdpbf16ps` 16 x 16 x 32 products.
        ///
        /// # Safety
        /// AMX usable, tile state permitted (see the engine's `cpu` module).
        pub unsafe fn amx() -> f64 {
            let mut cfg = Cfg([0; 64]);
            cfg.0[0] = 1; // palette 1
            for t in 0..8 {
                cfg.0[16 + 2 * t] = 64; // 64 bytes per row
                cfg.0[48 + t] = 16; // 16 rows
            }
            let iters = N / 4;
            let t = Instant::now();
            // SAFETY: the caller's contract; tiles hold whatever they hold (the products are
            // only timed), the configuration is valid for palette 1.
            unsafe {
                asm!(
                    "ldtilecfg [{cfg}]",
                    "tilezero tmm0", "tilezero tmm1", "tilezero tmm2", "tilezero tmm3",
                    "tilezero tmm4", "tilezero tmm5", "tilezero tmm6",
                    "2:",
                    "tdpbf16ps tmm0, tmm4, tmm6",
                    "tdpbf16ps tmm1, tmm5, tmm6",
                    "tdpbf16ps tmm2, tmm4, tmm5",
                    "tdpbf16ps tmm3, tmm5, tmm4",
                    "dec {n}",
                    "jnz 2b",
                    "tilerelease",
                    cfg = in(reg) &cfg as *const Cfg,
                    n = inout(reg) iters => _,
                    options(nostack),
                );
            }
            (iters * 4 * 16 * 16 * 32 * 2) as f64 / t.elapsed().as_secs_f64() / 1e9
        }
    }
}
