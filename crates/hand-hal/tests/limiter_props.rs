//! The limiter's bounds hold on random command streams.

use std::time::Duration;

use hand_hal::safety::{Limiter, LimiterConfig};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn output_in_range_rate_and_accel_bounded(
        rate in 0.5f32..20.0, accel in 1.0f32..200.0,
        stream in prop::collection::vec((prop::array::uniform5(-2.0f32..3.0), 1u64..30), 1..200),
    ) {
        let mut l = Limiter::new(LimiterConfig { max_rate: rate, max_accel: accel }, [0.0; 5]).unwrap();
        let mut prev = l.output();
        let mut prev_v = [0.0f32; 5];
        let mut clamped = [false; 5];
        for (target, ms) in stream {
            let dt = Duration::from_millis(ms);
            let h = dt.as_secs_f32();
            let out = l.step(target, dt).unwrap();
            for i in 0..5 {
                prop_assert!((0.0..=1.0).contains(&out[i]));
                let v = (out[i] - prev[i]) / h;
                prop_assert!(v.abs() <= rate + 1e-3, "rate {} > {}", v, rate);
                // At the ends of the stroke the position clamp can shorten a step, so the
                // measured velocity change is only checked between unclamped steps.
                let at_end = out[i] == 0.0 || out[i] == 1.0;
                if !at_end && !clamped[i] {
                    prop_assert!((v - prev_v[i]).abs() <= accel * h + 1e-3, "accel {} > {}", (v - prev_v[i]).abs() / h, accel);
                }
                clamped[i] = at_end;
                prev_v[i] = v;
            }
            prev = out;
        }
    }
}
