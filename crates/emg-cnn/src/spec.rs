//! Model description: the layer stack, the input shape and what the classes mean.
//!
//! A [`ModelSpec`] is plain data (it is what a weights file carries in its metadata). Checking it
//! with [`ModelSpec::plan`] gives every layer's input and output shape, or a [`SpecError`] that
//! names the layer and the field that is wrong.

use serde::{Deserialize, Serialize};

/// Activation applied after a convolution or dense layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// Identity.
    #[default]
    None,
    /// max(x, 0).
    Relu,
}

/// Convolution padding mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Padding {
    /// TensorFlow/Keras `same`: `out = ceil(in / stride)`,
    /// `pad_total = max((out - 1) * stride + kernel - in, 0)`, `pad_left = pad_total / 2`
    /// (rounded down), `pad_right` the rest.
    Same,
    /// No padding: `out = (in - kernel) / stride + 1` (rounded down); needs `in >= kernel`.
    Valid,
}

/// One layer of the stack.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
pub enum Layer {
    /// 1-D convolution over time, channels-last.
    Conv1d {
        /// Output channels.
        filters: usize,
        /// Kernel length in samples.
        kernel: usize,
        /// Stride in samples.
        stride: usize,
        /// `same` or `valid`.
        padding: Padding,
        /// `relu` or `none`.
        #[serde(default)]
        activation: Activation,
    },
    /// [T, C] -> [T * C], row-major (time-major, channels-last: index `t * C + c`).
    Flatten,
    /// Fully connected layer over a flat vector.
    Dense {
        /// Output units.
        units: usize,
        /// `relu` or `none`.
        #[serde(default)]
        activation: Activation,
    },
    /// Dropout: a no-op at inference, kept so that a training graph maps 1:1.
    Dropout,
    /// Softmax over the last axis; only as the final layer.
    Softmax,
}

/// Input window shape: time samples x channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputShape {
    /// Samples per window (200 for 100 ms at 2 kHz).
    pub time: usize,
    /// Electrodes (8 in the paper).
    pub channels: usize,
}

/// A complete model description.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// Window shape the model expects.
    pub input: InputShape,
    /// Sample rate the model was trained at, in Hz.
    pub sample_rate_hz: f64,
    /// Unit of the input samples (e.g. "mV").
    pub units: String,
    /// One name per output class, in output order.
    pub class_names: Vec<String>,
    /// The layer stack.
    pub layers: Vec<Layer>,
}

/// The sample rates a model may declare, samples/s.
pub const SAMPLE_RATE_HZ: (f64, f64) = (50.0, 100_000.0);

/// Whether `units` names a unit a model's input can be in: volts at some scale, or a device's
/// integer counts (`counts`, or a name ending in ` counts`, at most 64 printable characters).
pub fn known_units(units: &str) -> bool {
    let printable = units.len() <= 64 && !units.chars().any(char::is_control);
    matches!(units, "mV" | "uV" | "\u{b5}V" | "V") || (printable && (units == "counts" || (units.ends_with(" counts") && !units.trim_end_matches("counts").trim().is_empty())))
}

/// The 15 gestures of the Khushaba & Kodagoda data set (paper, Table VI order).
pub const PAPER_CLASSES: [&str; 15] = [
    "Thumb",
    "Index",
    "Middle",
    "Ring",
    "Little",
    "Thumb-Index",
    "Thumb-Middle",
    "Thumb-Ring",
    "Thumb-Little",
    "Hand Close",
    "Index-Middle",
    "Middle-Ring",
    "Ring-Little",
    "Index-Middle-Ring",
    "Middle-Ring-Little",
];

impl ModelSpec {
    /// The network of the paper's Table I: 200 x 8 input at 2 kHz, six `same`-padded stride-2
    /// ReLU convolutions of 512 filters (kernels 64, 32, 16, 8, 4, 2), flatten, dropout, dense 64
    /// ReLU, dropout, dense 15, softmax. 16,650,255 parameters.
    pub fn table1() -> Self {
        let mut layers = Vec::new();
        for kernel in [64, 32, 16, 8, 4, 2] {
            layers.push(Layer::Conv1d { filters: 512, kernel, stride: 2, padding: Padding::Same, activation: Activation::Relu });
        }
        layers.extend([
            Layer::Flatten,
            Layer::Dropout,
            Layer::Dense { units: 64, activation: Activation::Relu },
            Layer::Dropout,
            Layer::Dense { units: 15, activation: Activation::None },
            Layer::Softmax,
        ]);
        ModelSpec { input: InputShape { time: 200, channels: 8 }, sample_rate_hz: 2000.0, units: "mV".to_string(), class_names: PAPER_CLASSES.iter().map(|s| s.to_string()).collect(), layers }
    }

    /// Checks the stack and computes every layer's shapes.
    ///
    /// Every dimension must be >= 1 and every product the engine forms from them (tensor
    /// element counts, activation lengths, padded buffers, operations per window) must fit in
    /// a `usize` / `u64`: an overflow is an error naming the layer and the field, never a
    /// wrapped-around value. Whether the result fits in memory is checked separately, against
    /// [`crate::LoadLimits`].
    pub fn plan(&self) -> Result<Vec<LayerPlan>, SpecError> {
        let err = |layer: Option<usize>, field: &'static str, reason: String| SpecError { layer, field, reason };
        if self.input.time == 0 || self.input.channels == 0 {
            return Err(err(None, "input", format!("time and channels must be >= 1, found {} x {}", self.input.time, self.input.channels)));
        }
        if self.input.time.checked_mul(self.input.channels).is_none() {
            return Err(err(None, "input", format!("time x channels overflows: {} x {}", self.input.time, self.input.channels)));
        }
        let (lo, hi) = SAMPLE_RATE_HZ;
        if !(self.sample_rate_hz >= lo && self.sample_rate_hz <= hi) {
            return Err(err(None, "sample_rate_hz", format!("must be in [{lo}, {hi}] samples/s (surface EMG is sampled at 100 Hz to a few kHz), found {}", self.sample_rate_hz)));
        }
        if !known_units(&self.units) {
            return Err(err(None, "units", format!("must name the input's unit: \"mV\", \"uV\", \"V\", or a device's counts (\"counts\", \"Myo counts\"); found {:?}", self.units)));
        }
        if self.layers.is_empty() {
            return Err(err(None, "layers", "the stack is empty".into()));
        }
        let mut shape = Shape::Seq { time: self.input.time, channels: self.input.channels };
        let mut plans = Vec::with_capacity(self.layers.len());
        let (mut params, mut flops) = (0usize, 0u64);
        for (i, layer) in self.layers.iter().enumerate() {
            let at = Some(i);
            let overflow = |field: &'static str, what: String| err(at, field, format!("{what} overflows"));
            let plan = match (*layer, shape) {
                (Layer::Conv1d { filters, kernel, stride, padding, activation }, Shape::Seq { time, channels }) => {
                    for (field, v) in [("filters", filters), ("kernel", kernel), ("stride", stride)] {
                        if v == 0 {
                            return Err(err(at, field, "must be >= 1, found 0".into()));
                        }
                    }
                    let (out, pad_left, pad_right) = match padding {
                        Padding::Same => {
                            let out = time.div_ceil(stride);
                            // The last patch ends at (out - 1) * stride + kernel.
                            let span = (out - 1)
                                .checked_mul(stride)
                                .and_then(|v| v.checked_add(kernel))
                                .ok_or_else(|| overflow("kernel", format!("(output {out} - 1) x stride {stride} + kernel {kernel}")))?;
                            let total = span.saturating_sub(time);
                            (out, total / 2, total - total / 2)
                        }
                        Padding::Valid => {
                            if time < kernel {
                                return Err(err(at, "kernel", format!("valid padding needs input length >= kernel, found input {time} < kernel {kernel}")));
                            }
                            ((time - kernel) / stride + 1, 0, 0)
                        }
                    };
                    if out == 0 {
                        return Err(err(at, "stride", format!("the output has length 0 (input {time}, kernel {kernel}, stride {stride})")));
                    }
                    // Padded input buffer, patch matrix, weights, output, operations: all checked.
                    (time + pad_left + pad_right).checked_mul(channels).ok_or_else(|| overflow("padding", format!("padded input ({pad_left} + {time} + {pad_right}) x {channels} channels")))?;
                    let weights =
                        kernel.checked_mul(channels).and_then(|v| v.checked_mul(filters)).ok_or_else(|| overflow("filters", format!("weight [{kernel}, {channels}, {filters}] element count")))?;
                    out.checked_mul(filters).ok_or_else(|| overflow("filters", format!("output {out} x {filters} filters")))?;
                    let layer_params = weights.checked_add(filters).ok_or_else(|| overflow("filters", "parameter count".to_string()))?;
                    let layer_flops =
                        (out as u64).checked_mul(weights as u64).and_then(|v| v.checked_mul(2)).ok_or_else(|| overflow("filters", format!("operations per window (2 x {out} x {weights})")))?;
                    params = params.checked_add(layer_params).ok_or_else(|| overflow("filters", "total parameter count".into()))?;
                    flops = flops.checked_add(layer_flops).ok_or_else(|| overflow("filters", "total operations per window".into()))?;
                    LayerPlan::Conv(ConvPlan { in_time: time, in_channels: channels, out_time: out, filters, kernel, stride, pad_left, pad_right, activation })
                }
                (Layer::Conv1d { .. }, Shape::Flat(_)) => return Err(err(at, "type", "conv1d needs a [time, channels] input, found a flat vector".into())),
                (Layer::Flatten, Shape::Seq { time, channels }) => LayerPlan::Flatten { len: time.checked_mul(channels).ok_or_else(|| overflow("type", format!("flatten of {time} x {channels}")))? },
                (Layer::Flatten, Shape::Flat(len)) => LayerPlan::Flatten { len },
                (Layer::Dense { units, activation }, Shape::Flat(inputs)) => {
                    if units == 0 {
                        return Err(err(at, "units", "must be >= 1, found 0".into()));
                    }
                    let weights = inputs.checked_mul(units).ok_or_else(|| overflow("units", format!("weight [{inputs}, {units}] element count")))?;
                    let layer_params = weights.checked_add(units).ok_or_else(|| overflow("units", "parameter count".into()))?;
                    let layer_flops = (weights as u64).checked_mul(2).ok_or_else(|| overflow("units", format!("operations per window (2 x {weights})")))?;
                    params = params.checked_add(layer_params).ok_or_else(|| overflow("units", "total parameter count".into()))?;
                    flops = flops.checked_add(layer_flops).ok_or_else(|| overflow("units", "total operations per window".into()))?;
                    LayerPlan::Dense(DensePlan { inputs, units, activation })
                }
                (Layer::Dense { .. }, Shape::Seq { .. }) => return Err(err(at, "type", "dense needs a flat input: put a flatten layer before it".into())),
                (Layer::Dropout, _) => LayerPlan::Identity,
                (Layer::Softmax, s) => {
                    if i + 1 != self.layers.len() {
                        return Err(err(at, "type", "softmax is only supported as the last layer".into()));
                    }
                    if !matches!(s, Shape::Flat(_)) {
                        return Err(err(at, "type", "softmax needs a flat input".into()));
                    }
                    LayerPlan::Softmax
                }
            };
            shape = match plan {
                LayerPlan::Conv(c) => Shape::Seq { time: c.out_time, channels: c.filters },
                LayerPlan::Flatten { len } => Shape::Flat(len),
                LayerPlan::Dense(d) => Shape::Flat(d.units),
                LayerPlan::Identity | LayerPlan::Softmax => shape,
            };
            plans.push(plan);
        }
        // Parameters as f32 bytes must fit too (the footprint is counted in bytes).
        if params.checked_mul(4).is_none() {
            return Err(err(None, "layers", format!("{params} parameters x 4 bytes overflows")));
        }
        match shape {
            Shape::Flat(n) if n == self.class_names.len() => Ok(plans),
            Shape::Flat(n) => Err(err(None, "class_names", format!("the network has {n} outputs but {} class names are given", self.class_names.len()))),
            Shape::Seq { .. } => Err(err(None, "layers", "the stack must end in a flat vector (add flatten/dense)".into())),
        }
    }

    /// Number of trainable parameters (weights and biases).
    pub fn param_count(&self) -> Result<usize, SpecError> {
        // `plan` checked that every per-layer count and their sum fit.
        Ok(self.plan()?.iter().map(LayerPlan::param_count).sum())
    }

    /// Floating-point operations of one forward pass (2 per multiply-add, convolutions and dense
    /// layers only).
    pub fn flops(&self) -> Result<u64, SpecError> {
        // `plan` checked that every per-layer figure and their sum fit.
        Ok(self
            .plan()?
            .iter()
            .map(|p| match p {
                LayerPlan::Conv(c) => 2 * c.out_time as u64 * (c.kernel * c.in_channels * c.filters) as u64,
                LayerPlan::Dense(d) => 2 * (d.inputs * d.units) as u64,
                _ => 0,
            })
            .sum())
    }
}

#[derive(Debug, Clone, Copy)]
enum Shape {
    Seq { time: usize, channels: usize },
    Flat(usize),
}

/// A checked convolution with its shapes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvPlan {
    /// Input samples.
    pub in_time: usize,
    /// Input channels.
    pub in_channels: usize,
    /// Output samples.
    pub out_time: usize,
    /// Output channels.
    pub filters: usize,
    /// Kernel length.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Zero samples before the input.
    pub pad_left: usize,
    /// Zero samples after the input.
    pub pad_right: usize,
    /// Activation.
    pub activation: Activation,
}

impl ConvPlan {
    /// Canonical weight shape `[kernel, in_channels, filters]`.
    pub fn weight_shape(&self) -> [usize; 3] {
        [self.kernel, self.in_channels, self.filters]
    }
}

/// A checked dense layer with its shapes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DensePlan {
    /// Input length.
    pub inputs: usize,
    /// Output units.
    pub units: usize,
    /// Activation.
    pub activation: Activation,
}

/// One checked layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LayerPlan {
    /// Convolution.
    Conv(ConvPlan),
    /// Flatten to this length (a no-op on channels-last memory).
    Flatten {
        /// Flat length.
        len: usize,
    },
    /// Dense layer.
    Dense(DensePlan),
    /// Dropout at inference.
    Identity,
    /// Final softmax.
    Softmax,
}

impl LayerPlan {
    /// Trainable parameters of this layer.
    pub fn param_count(&self) -> usize {
        match self {
            LayerPlan::Conv(c) => c.kernel * c.in_channels * c.filters + c.filters,
            LayerPlan::Dense(d) => d.inputs * d.units + d.units,
            _ => 0,
        }
    }
}

/// An architecture that cannot be run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}: field `{field}`: {reason}", match .layer { Some(i) => format!("layer {i}"), None => "model".to_string() })]
pub struct SpecError {
    /// Index into `layers`, or `None` for a model-level field.
    pub layer: Option<usize>,
    /// Field name.
    pub field: &'static str,
    /// What is wrong, with the value found.
    pub reason: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table1_matches_the_paper() {
        let spec = ModelSpec::table1();
        let plan = spec.plan().unwrap();
        let outs: Vec<usize> = plan.iter().filter_map(|p| if let LayerPlan::Conv(c) = p { Some(c.out_time) } else { None }).collect();
        assert_eq!(outs, [100, 50, 25, 13, 7, 4]);
        let per_layer: Vec<usize> = plan.iter().map(LayerPlan::param_count).filter(|&n| n > 0).collect();
        assert_eq!(per_layer, [262656, 8389120, 4194816, 2097664, 1049088, 524800, 131136, 975]);
        assert_eq!(spec.param_count().unwrap(), 16_650_255);
        // 1.1747 GFLOP per window, as the engine issue states.
        assert_eq!(spec.flops().unwrap(), 1_174_669_184); // 1.1747 GFLOP per window
    }

    #[test]
    fn same_padding_follows_keras() {
        // Layer 1: in 200, k 64, s 2 -> out 100, pad_total 62 -> 31 / 31.
        // Layer 4: in 25, k 8, s 2 -> out 13, pad_total 7 -> 3 / 4 (asymmetric, extra on the right).
        let plan = ModelSpec::table1().plan().unwrap();
        let LayerPlan::Conv(c1) = plan[0] else { panic!() };
        assert_eq!((c1.pad_left, c1.pad_right), (31, 31));
        let LayerPlan::Conv(c4) = plan[3] else { panic!() };
        assert_eq!((c4.in_time, c4.out_time, c4.pad_left, c4.pad_right), (25, 13, 3, 4));
    }

    #[test]
    fn bad_stacks_name_layer_and_field() {
        let mut spec = ModelSpec::table1();
        spec.layers.remove(6); // flatten
        let e = spec.plan().unwrap_err();
        assert_eq!(e.layer, Some(7));
        assert!(e.to_string().contains("put a flatten layer before it"), "{e}");

        let mut spec = ModelSpec::table1();
        spec.class_names.pop();
        let e = spec.plan().unwrap_err();
        assert_eq!(e.to_string(), "model: field `class_names`: the network has 15 outputs but 14 class names are given");

        let mut spec = ModelSpec::table1();
        spec.layers[2] = Layer::Conv1d { filters: 512, kernel: 0, stride: 2, padding: Padding::Same, activation: Activation::Relu };
        assert_eq!(spec.plan().unwrap_err().to_string(), "layer 2: field `kernel`: must be >= 1, found 0");

        let mut spec = ModelSpec::table1();
        spec.input.time = 10;
        spec.layers[0] = Layer::Conv1d { filters: 4, kernel: 64, stride: 2, padding: Padding::Valid, activation: Activation::Relu };
        assert!(spec.plan().unwrap_err().to_string().contains("input 10 < kernel 64"));
    }

    /// A spec edited to a rate no EMG stream has, or to no unit, is refused naming the field
    /// (Python loaded 1 Hz and 1e308 Hz without a word).
    #[test]
    fn absurd_rates_and_other_units_are_refused() {
        for rate in [1.0, 49.9, 1e308, f64::INFINITY, f64::NAN, 0.0, -200.0] {
            let mut s = ModelSpec::table1();
            s.sample_rate_hz = rate;
            let e = s.plan().unwrap_err().to_string();
            assert!(e.contains("sample_rate_hz") && e.contains("must be in [50, 100000] samples/s"), "{rate}: {e}");
        }
        for units in ["", "  ", "m\nV", "x", "mv", " counts", "Myo\ncounts"] {
            let mut s = ModelSpec::table1();
            s.units = units.into();
            let e = s.plan().unwrap_err().to_string();
            assert!(e.contains("units") && e.contains("must name the input's unit"), "{units:?}: {e}");
        }
        for units in ["mV", "uV", "V", "counts", "Myo counts"] {
            let mut s = ModelSpec::table1();
            s.units = units.into();
            assert!(s.plan().is_ok(), "{units:?}");
        }
        let mut s = ModelSpec::table1();
        s.sample_rate_hz = 200.0;
        assert!(s.plan().is_ok(), "an armband's 200 Hz");
    }

    #[test]
    fn spec_json_round_trip() {
        let spec = ModelSpec::table1();
        let json = serde_json::to_string(&spec).unwrap();
        let back: ModelSpec = serde_json::from_str(&json).unwrap();
        assert_eq!(spec, back);
    }
}
