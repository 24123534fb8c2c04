//! The buffers of a forward pass: one slot per step's output, laid out once at build time.

use crate::spec::{LayerPlan, ModelSpec};
/// Layout of one activation tensor between compute layers, per window.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Slot {
    /// Floats per window, padding included.
    pub(crate) window_stride: usize,
    /// Offset of the first real value in a window (left padding * channels).
    pub(crate) offset: usize,
    /// Real floats per window (time * channels, or the flat length).
    pub(crate) len: usize,
}

#[derive(Debug, Clone, Copy)]
pub(crate) enum Step {
    Conv { layer: usize },
    Dense { layer: usize },
}

impl Step {
    pub(crate) fn layer(&self) -> usize {
        match *self {
            Step::Conv { layer } | Step::Dense { layer } => layer,
        }
    }
}

/// The compute steps of a checked plan, the per-window layout of every activation buffer
/// (`slots[i]` is the input of `steps[i]`, the last one the output) and whether a softmax ends
/// the stack. [`crate::Footprint`] sums the same slots, so the limits check exactly what a
/// session allocates. Every product here was checked by [`ModelSpec::plan`].
pub(crate) fn layout(spec: &ModelSpec, plan: &[LayerPlan]) -> (Vec<Step>, Vec<Slot>, bool) {
    let mut steps = Vec::new();
    let mut slots = Vec::new();
    let mut cur_len = spec.input.time * spec.input.channels;
    let mut softmax = false;
    for (i, p) in plan.iter().enumerate() {
        match p {
            LayerPlan::Conv(c) => {
                let window_stride = (c.pad_left + c.in_time + c.pad_right) * c.in_channels;
                debug_assert!((c.out_time - 1) * c.stride + c.kernel <= c.pad_left + c.in_time + c.pad_right);
                slots.push(Slot { window_stride, offset: c.pad_left * c.in_channels, len: c.in_time * c.in_channels });
                steps.push(Step::Conv { layer: i });
                cur_len = c.out_time * c.filters;
            }
            LayerPlan::Dense(d) => {
                slots.push(Slot { window_stride: d.inputs, offset: 0, len: d.inputs });
                steps.push(Step::Dense { layer: i });
                cur_len = d.units;
            }
            LayerPlan::Softmax => softmax = true,
            LayerPlan::Flatten { .. } | LayerPlan::Identity => {}
        }
    }
    slots.push(Slot { window_stride: cur_len, offset: 0, len: cur_len });
    (steps, slots, softmax)
}

/// `n` zeroed floats, or `None` if the allocator refuses (instead of aborting the process).
pub(crate) fn try_zeroed(n: usize) -> Option<Vec<f32>> {
    if n == 0 {
        return Some(Vec::new());
    }
    let layout = std::alloc::Layout::array::<f32>(n).ok()?;
    // SAFETY: the layout has a non-zero size. A non-null result is a zeroed allocation from the
    // global allocator with exactly the layout `Vec<f32>` uses for capacity `n`, and all-zero
    // bytes are `n` valid `0.0f32` values.
    unsafe {
        let p = std::alloc::alloc_zeroed(layout) as *mut f32;
        if p.is_null() {
            return None;
        }
        Some(Vec::from_raw_parts(p, n, n))
    }
}

/// `n` zeroed bf16 slots, or `None` if the allocator refuses.
pub(crate) fn try_zeroed16(n: usize) -> Option<Vec<u16>> {
    let mut v = Vec::new();
    v.try_reserve_exact(n).ok()?;
    v.resize(n, 0);
    Some(v)
}

/// bf16 values between windows of a bf16 buffer of `slot`.
#[cfg(target_arch = "x86_64")]
pub(crate) fn stride16(slot: &Slot) -> usize {
    slot.window_stride + crate::kernels::amx::SLACK
}
