//! bf16 against f32 on the shipped model: windows of 200 samples ending on multiples of the hop,
//! as the daemon classifies them, from two training and two held-out simulated subjects, each
//! classified by an f32 and a bf16 session (AMX where it runs, else emulated bf16), each
//! precision's probabilities through its own n = 5 voter.
//!
//! The model card's figure (24,000 windows at the daemon's 10 ms hop, release) comes from
//! `cargo run --release -p emg-hand-tests --example bf16_agreement`. This test runs a smaller
//! sample in the debug suite, at a 50 ms hop (hop 100) so that 150 windows per subject span
//! 7.5 s, two holds and their transition rather than part of one hold. Its floor is looser
//! than the 99.9 %: over 600 windows 99.9 % would allow no disagreement at all, and
//! the disagreements are near-ties (f32 top-2 margin below 0.01 where measured) whose count in
//! a few hundred windows is a small-number draw; a kernel change that only reorders sums may
//! move one or two of them. 99.5 % allows 3 (measured: 1). A broken bf16 path agrees at about
//! chance or worse, which the negative control below checks that the measure detects (a bf16
//! session fed zeroed windows: 0 % agreement).

#[path = "support/agreement.rs"]
mod agreement;

use std::time::Instant;

fn plan(subjects: Vec<u64>, windows_per_subject: usize, break_bf16: bool) -> agreement::Plan {
    agreement::Plan { subjects, session_offset: 1000, windows_per_subject, hop: 100, fifo: 5, batch: 1, break_bf16, precision: emg_cnn::Precision::Bf16 }
}

/// The opt-in int8 precision (AVX512_VNNI, else AVX2: the same bits) on the same windows. Over
/// 24,000 windows it agreed on 99.74 % with the shipped file (models/README.md), so 600 windows
/// expect 1-2 disagreements (measured: 1 on the AVX-512 f32 kernel); the floors allow 6
/// (arg-max) and 9 (voted), as the f32 reference's kernel (and so its near-ties) differs
/// between CPUs. (One weight scale per filter, 99.45 % over 24,000, also gave 1 here: 600
/// windows cannot tell the two apart; the example's 24,000 do.)
#[test]
fn int8_agrees_with_f32_on_simulated_subjects() {
    if !emg_cnn::Kernel::Avx2Int8.is_supported() {
        println!("skipped: this CPU runs neither int8 kernel (AVX512_VNNI, AVX2 + FMA)");
        return;
    }
    let model = agreement::shipped_model();
    let report = agreement::run(&model, &agreement::Plan { precision: emg_cnn::Precision::Int8, ..plan(vec![1, 2, 101, 102], 150, false) });
    report.print();
    assert_eq!(report.windows, 600);
    assert!(report.argmax_pct() >= 99.0, "arg-max agreement {:.2} % < 99 %", report.argmax_pct());
    assert!(report.voted_pct() >= 98.5, "voted agreement {:.2} % < 98.5 %", report.voted_pct());
    let (a32, a8) = report.accuracy_pct();
    assert!((a32 - a8).abs() <= 1.0, "window accuracy f32 {a32:.1} % vs int8 {a8:.1} %");
    let broken = agreement::run(&model, &agreement::Plan { precision: emg_cnn::Precision::Int8, ..plan(vec![101], 60, true) });
    assert!(broken.argmax_pct() < 50.0, "a zeroed int8 input still agreed {:.1} %", broken.argmax_pct());
}

#[test]
fn bf16_agrees_with_f32_on_simulated_subjects() {
    let model = agreement::shipped_model();
    let t0 = Instant::now();
    let report = agreement::run(&model, &plan(vec![1, 2, 101, 102], 150, false));
    report.print();
    println!("took {:.1} s", t0.elapsed().as_secs_f64());
    assert_eq!(report.windows, 600);
    assert!(report.argmax_pct() >= 99.5, "arg-max agreement {:.2} % < 99.5 %", report.argmax_pct());
    // One flipped window can change several voted decisions (a majority that forms or breaks a
    // window earlier or later, and with no majority the latest window passes through), so the
    // voted floor allows 6 of 600 (measured: 2).
    assert!(report.voted_pct() >= 99.0, "voted agreement {:.2} % < 99 %", report.voted_pct());
    // Both precisions classify: well above chance (1/15) on these subjects.
    let (a32, a16) = report.accuracy_pct();
    assert!(a32 > 30.0 && a16 > 30.0, "window accuracy f32 {a32:.1} %, bf16 {a16:.1} %");
    assert!((a32 - a16).abs() <= 1.0, "window accuracy f32 {a32:.1} % vs bf16 {a16:.1} %");

    // Negative control: the same measure on a broken bf16 path (every window it sees zeroed)
    // must fall far below the floor.
    let broken = agreement::run(&model, &plan(vec![101], 60, true));
    println!("broken bf16: argmax agreement {:.1} %, voted {:.1} %", broken.argmax_pct(), broken.voted_pct());
    assert!(broken.argmax_pct() < 50.0, "a zeroed bf16 input still agreed {:.1} %", broken.argmax_pct());
}
