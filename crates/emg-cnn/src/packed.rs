//! The engine's weights packed per kernel, each made once, on first use, and kept beside the model.

use std::sync::OnceLock;

use crate::model::Model;
use crate::spec::LayerPlan;

/// The packed weight layouts of a model, one slot per layout, each filled at most once.
#[derive(Debug, Clone, Default)]
pub(crate) struct PackCache {
    /// AVX-512 f32 panels, exact weights.
    #[cfg(target_arch = "x86_64")]
    f32: OnceLock<Vec<Option<crate::kernels::avx512::PackedF32>>>,
    /// AVX-512 f32 panels of the bf16-rounded weights (emulated bf16).
    #[cfg(target_arch = "x86_64")]
    f32_bf16: OnceLock<Vec<Option<crate::kernels::avx512::PackedF32>>>,
    /// AMX bf16 B tiles.
    #[cfg(target_arch = "x86_64")]
    amx: OnceLock<Vec<Option<crate::kernels::amx::PackedAmx>>>,
    /// Canonical conv weights rounded to bf16 (the faer kernel at bf16 precision).
    rounded: OnceLock<Vec<Option<Vec<f32>>>>,
    /// Int8 weights of the layers `Precision::Int8` quantizes (`None` for every other layer).
    #[cfg(target_arch = "x86_64")]
    int8: OnceLock<Vec<Option<crate::kernels::vnni::PackedI8>>>,
}

/// Fills `cell` with `make()` unless it is full; `None` if `make` fails (a refused allocation).
pub(crate) fn fill<T>(cell: &OnceLock<T>, make: impl FnOnce() -> Option<T>) -> Option<&T> {
    if let Some(v) = cell.get() {
        return Some(v);
    }
    let v = make()?;
    // Another thread may have won the race: either value is the same.
    let _ = cell.set(v);
    cell.get()
}

impl Model {
    /// One entry per layer, `Some(make(k, n, weight))` for convolutions.
    fn per_conv<T>(&self, make: impl Fn(usize, usize, &[f32]) -> Option<T>) -> Option<Vec<Option<T>>> {
        let mut out = Vec::new();
        out.try_reserve_exact(self.plan.len()).ok()?;
        for (i, p) in self.plan.iter().enumerate() {
            match (p, self.params(i)) {
                (LayerPlan::Conv(c), Some(w)) => out.push(Some(make(c.kernel * c.in_channels, c.filters, &w.weight)?)),
                _ => out.push(None),
            }
        }
        Some(out)
    }

    /// The conv weights as AVX-512 panels (`round`: rounded to bf16 first), packed on first use.
    #[cfg(target_arch = "x86_64")]
    pub(crate) fn packed_f32(&self, round: bool) -> Option<&[Option<crate::kernels::avx512::PackedF32>]> {
        let cell = if round { &self.packed.f32_bf16 } else { &self.packed.f32 };
        fill(cell, || self.per_conv(|k, n, w| crate::kernels::avx512::PackedF32::pack(w, k, n, round))).map(Vec::as_slice)
    }

    /// The conv weights as AMX bf16 B tiles, packed on first use.
    #[cfg(target_arch = "x86_64")]
    pub(crate) fn packed_amx(&self) -> Option<&[Option<crate::kernels::amx::PackedAmx>]> {
        fill(&self.packed.amx, || self.per_conv(crate::kernels::amx::PackedAmx::pack_kn)).map(Vec::as_slice)
    }

    /// The int8 weights of the layers `Precision::Int8` quantizes ([`crate::kernels::vnni::int8_layer`]:
    /// the input is a ReLU convolution's output, ...), `None` for the others; packed on first use.
    #[cfg(target_arch = "x86_64")]
    pub(crate) fn packed_i8(&self) -> Option<&[Option<crate::kernels::vnni::PackedI8>]> {
        fill(&self.packed.int8, || {
            let mut out = Vec::new();
            out.try_reserve_exact(self.plan.len()).ok()?;
            // The input of a layer comes from the previous compute layer (flatten and dropout
            // change nothing at inference).
            let mut relu_conv_before = false;
            for (i, p) in self.plan.iter().enumerate() {
                match (p, self.params(i)) {
                    (LayerPlan::Conv(c), Some(w)) => {
                        out.push(if crate::kernels::vnni::int8_layer(c, relu_conv_before) {
                            Some(crate::kernels::vnni::PackedI8::pack(c.kernel * c.in_channels, c.filters, &w.weight)?)
                        } else {
                            None
                        });
                        relu_conv_before = c.activation == crate::spec::Activation::Relu;
                    }
                    (LayerPlan::Dense(_), _) => {
                        out.push(None);
                        relu_conv_before = false;
                    }
                    _ => out.push(None),
                }
            }
            Some(out)
        })
        .map(Vec::as_slice)
    }

    /// The canonical conv weights rounded to bf16, made on first use.
    pub(crate) fn rounded_weights(&self) -> Option<&[Option<Vec<f32>>]> {
        fill(&self.packed.rounded, || {
            self.per_conv(|_, _, w| {
                let mut v = Vec::new();
                v.try_reserve_exact(w.len()).ok()?;
                v.extend(w.iter().map(|&x| crate::cpu::round_bf16(x)));
                Some(v)
            })
        })
        .map(Vec::as_slice)
    }

    /// Bytes of packed weight layouts this model holds now (built by the sessions so far), on
    /// top of [`Footprint::param_bytes`].
    pub fn packed_bytes(&self) -> u64 {
        let mut total = 0u64;
        #[cfg(target_arch = "x86_64")]
        {
            for cell in [&self.packed.f32, &self.packed.f32_bf16] {
                if let Some(v) = cell.get() {
                    total += v.iter().flatten().map(|p| p.bytes() as u64).sum::<u64>();
                }
            }
            if let Some(v) = self.packed.amx.get() {
                total += v.iter().flatten().map(|p| p.bytes() as u64).sum::<u64>();
            }
            if let Some(v) = self.packed.int8.get() {
                total += v.iter().flatten().map(|p| p.bytes() as u64).sum::<u64>();
            }
        }
        if let Some(v) = self.packed.rounded.get() {
            total += v.iter().flatten().map(|p| p.len() as u64 * 4).sum::<u64>();
        }
        total
    }
}
