//! SplitMix64 (Steele, Lea and Flood, 2014): 64 bits of state, one addition and a mix per draw.
//! The workspace's one seeded generator: a seed fixes every draw on every platform, so random
//! weights, the simulator's streams, prompt orders and fuzz cases replay from their seed.
#![no_std]

/// The generator; its state is the seed advanced by one golden-ratio step per draw.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1), from the top 53 bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// In `0..n` by remainder (slightly uneven for an `n` that is not a power of two; `0` when
    /// `n` is 0): for fuzz cases and shuffles, not for statistics.
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::SplitMix64;

    /// The published reference values for seed 1234567 (the first five outputs).
    #[test]
    fn the_stream_is_the_reference_splitmix64() {
        let mut r = SplitMix64(1_234_567);
        let want = [6_457_827_717_110_365_317, 3_203_168_211_198_807_973, 9_817_491_932_198_370_423, 4_593_380_528_125_082_431, 16_408_922_859_458_223_821];
        for w in want {
            assert_eq!(r.next_u64(), w);
        }
    }

    #[test]
    fn uniform_draws_stay_in_the_unit_interval_and_below_stays_below() {
        let mut r = SplitMix64(7);
        for _ in 0..10_000 {
            let u = r.next_f64();
            assert!((0.0..1.0).contains(&u));
            assert!(r.below(10) < 10);
        }
        assert_eq!(r.below(0), 0);
    }
}
