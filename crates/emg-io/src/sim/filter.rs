//! Second-order IIR sections (bilinear-transform designs, Direct Form I).

#[derive(Debug, Clone, Copy)]
pub(crate) struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
    x: [f64; 2],
    y: [f64; 2],
}

impl Biquad {
    fn from_coeffs(b0: f64, b1: f64, b2: f64, a0: f64, a1: f64, a2: f64) -> Self {
        Biquad { b: [b0 / a0, b1 / a0, b2 / a0], a: [a1 / a0, a2 / a0], x: [0.0; 2], y: [0.0; 2] }
    }

    /// Butterworth-style low-pass at `f` Hz (Q = 1/sqrt 2).
    pub fn lowpass(f: f64, fs: f64) -> Self {
        let w = 2.0 * std::f64::consts::PI * f / fs;
        let (s, c) = w.sin_cos();
        let alpha = s / (2.0 * std::f64::consts::FRAC_1_SQRT_2);
        Self::from_coeffs((1.0 - c) / 2.0, 1.0 - c, (1.0 - c) / 2.0, 1.0 + alpha, -2.0 * c, 1.0 - alpha)
    }

    /// Butterworth-style high-pass at `f` Hz.
    pub fn highpass(f: f64, fs: f64) -> Self {
        let w = 2.0 * std::f64::consts::PI * f / fs;
        let (s, c) = w.sin_cos();
        let alpha = s / (2.0 * std::f64::consts::FRAC_1_SQRT_2);
        Self::from_coeffs((1.0 + c) / 2.0, -(1.0 + c), (1.0 + c) / 2.0, 1.0 + alpha, -2.0 * c, 1.0 - alpha)
    }

    pub fn step(&mut self, x: f64) -> f64 {
        let y = self.b[0] * x + self.b[1] * self.x[0] + self.b[2] * self.x[1] - self.a[0] * self.y[0] - self.a[1] * self.y[1];
        self.x = [x, self.x[0]];
        self.y = [y, self.y[0]];
        y
    }
}

/// A band-pass made of two high-pass and two low-pass sections (4th order each side).
#[derive(Debug, Clone, Copy)]
pub(crate) struct BandPass {
    stages: [Biquad; 4],
}

impl BandPass {
    pub fn new(lo: f64, hi: f64, fs: f64) -> Self {
        BandPass { stages: [Biquad::highpass(lo, fs), Biquad::highpass(lo, fs), Biquad::lowpass(hi, fs), Biquad::lowpass(hi, fs)] }
    }

    pub fn step(&mut self, x: f64) -> f64 {
        self.stages.iter_mut().fold(x, |v, s| s.step(v))
    }
}
