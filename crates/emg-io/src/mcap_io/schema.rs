//! The messages of a session, their JSON Schemas and topics, and the check and decoding of one
//! message.

use serde::{Deserialize, Serialize};

use super::session::SessionMessage;

/// A chunk of raw samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawChunkMsg {
    /// Sequence number of the first frame.
    pub seq: u64,
    /// Timestamp of the first frame, ns.
    pub timestamp_ns: u64,
    /// Frames per second.
    pub sample_rate_hz: f64,
    /// Channels per frame.
    pub channels: u32,
    /// Frames in this message.
    pub frames: u32,
    /// `frames * channels` samples, channels-last, mV.
    pub data: Vec<f32>,
    /// Per-frame true gesture, -1 for none.
    pub labels: Vec<i16>,
    /// Per-channel mean absolute value over the chunk, for plotting.
    pub mean_abs: Vec<f32>,
}

/// One CNN decision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictionMsg {
    /// Time of the window's last frame, ns.
    pub timestamp_ns: u64,
    /// Sequence number of the window's last frame.
    pub window_seq: u64,
    /// Arg-max class.
    pub class: u32,
    /// Class probabilities.
    pub probabilities: Vec<f32>,
}

/// One voter decision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VoteMsg {
    /// Time, ns.
    pub timestamp_ns: u64,
    /// Voted class.
    pub class: u32,
    /// True if a class held the majority, false if it is the latest-class fallback.
    pub majority: bool,
    /// A window rejected with no rest class: the hand relaxed (`class` is the window's
    /// arg-max). Absent in recordings made before it existed.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub uncertain: bool,
}

/// Five finger values in [0, 1].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FingersMsg {
    /// Time, ns.
    pub timestamp_ns: u64,
    /// Thumb.
    pub thumb: f32,
    /// Index.
    pub index: f32,
    /// Middle.
    pub middle: f32,
    /// Ring.
    pub ring: f32,
    /// Little.
    pub little: f32,
}

impl FingersMsg {
    /// From an array in finger order.
    pub fn new(timestamp_ns: u64, f: [f32; 5]) -> Self {
        FingersMsg { timestamp_ns, thumb: f[0], index: f[1], middle: f[2], ring: f[3], little: f[4] }
    }
    /// As an array in finger order.
    pub fn values(&self) -> [f32; 5] {
        [self.thumb, self.index, self.middle, self.ring, self.little]
    }
}

/// Something that happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventMsg {
    /// Time, ns.
    pub timestamp_ns: u64,
    /// `label`, `fault`, `recovered`, `config`, `gap`, or `trial` (the start of a trial in a
    /// session written by [`crate::session_write`]).
    pub kind: String,
    /// Free text.
    pub detail: String,
    /// For `label`: the gesture now performed (-1 for rest); for `trial`: its repetition.
    pub label: Option<i32>,
}

/// Topic, schema name and JSON Schema of each channel.
pub const CHANNELS: [(&str, &str, &str); 6] = [
    ("/emg/raw", "emg_hand.RawChunk", RAW_SCHEMA),
    ("/cnn/prediction", "emg_hand.Prediction", PREDICTION_SCHEMA),
    ("/vote", "emg_hand.Vote", VOTE_SCHEMA),
    ("/fingers/command", "emg_hand.Fingers", FINGERS_SCHEMA),
    ("/fingers/position", "emg_hand.Fingers", FINGERS_SCHEMA),
    ("/events", "emg_hand.Event", EVENT_SCHEMA),
];

const RAW_SCHEMA: &str = r#"{"title":"emg_hand.RawChunk","type":"object","properties":{"seq":{"type":"integer"},"timestamp_ns":{"type":"integer"},"sample_rate_hz":{"type":"number"},"channels":{"type":"integer"},"frames":{"type":"integer"},"data":{"type":"array","items":{"type":"number"}},"labels":{"type":"array","items":{"type":"integer"}},"mean_abs":{"type":"array","items":{"type":"number"}}},"required":["seq","timestamp_ns","sample_rate_hz","channels","frames","data","labels","mean_abs"]}"#;
const PREDICTION_SCHEMA: &str = r#"{"title":"emg_hand.Prediction","type":"object","properties":{"timestamp_ns":{"type":"integer"},"window_seq":{"type":"integer"},"class":{"type":"integer"},"probabilities":{"type":"array","items":{"type":"number"}}},"required":["timestamp_ns","window_seq","class","probabilities"]}"#;
const VOTE_SCHEMA: &str = r#"{"title":"emg_hand.Vote","type":"object","properties":{"timestamp_ns":{"type":"integer"},"class":{"type":"integer"},"majority":{"type":"boolean"},"uncertain":{"type":"boolean"}},"required":["timestamp_ns","class","majority"]}"#;
const FINGERS_SCHEMA: &str = r#"{"title":"emg_hand.Fingers","type":"object","properties":{"timestamp_ns":{"type":"integer"},"thumb":{"type":"number"},"index":{"type":"number"},"middle":{"type":"number"},"ring":{"type":"number"},"little":{"type":"number"}},"required":["timestamp_ns","thumb","index","middle","ring","little"]}"#;
const EVENT_SCHEMA: &str = r#"{"title":"emg_hand.Event","type":"object","properties":{"timestamp_ns":{"type":"integer"},"kind":{"type":"string"},"detail":{"type":"string"},"label":{"type":["integer","null"]}},"required":["timestamp_ns","kind","detail"]}"#;

/// Channels a raw chunk may have.
pub const MAX_RAW_CHANNELS: u32 = 1024;

/// A raw chunk's fields agree with each other; nothing is allocated from them.
pub(super) fn check_raw(r: &RawChunkMsg) -> Result<(), String> {
    if r.channels == 0 || r.channels > MAX_RAW_CHANNELS {
        return Err(format!("{} channels (1 to {MAX_RAW_CHANNELS} accepted)", r.channels));
    }
    if !(r.sample_rate_hz.is_finite() && r.sample_rate_hz > 0.0) {
        return Err(format!("sample_rate_hz {} is not a positive number", r.sample_rate_hz));
    }
    let (frames, channels) = (u64::from(r.frames), u64::from(r.channels));
    if r.data.len() as u64 != frames * channels {
        return Err(format!("{} samples for {frames} frames x {channels} channels", r.data.len()));
    }
    if r.labels.len() as u64 != frames {
        return Err(format!("{} labels for {frames} frames", r.labels.len()));
    }
    if r.mean_abs.len() as u64 != channels {
        return Err(format!("{} mean_abs values for {channels} channels", r.mean_abs.len()));
    }
    // JSON has no NaN or infinity (the recorder writes neither); a number past the f32 range
    // (1e39) would decode to one.
    if let Some(i) = r.data.iter().position(|v| !v.is_finite()) {
        return Err(format!("sample {i} (frame {}, channel {}) is {}: not a finite number of mV", i / r.channels.max(1) as usize, i % r.channels.max(1) as usize, r.data[i]));
    }
    if r.seq.checked_add(frames).is_none() {
        return Err(format!("seq {} + {frames} frames overflows", r.seq));
    }
    let span_ns = (frames as f64 * 1e9 / r.sample_rate_hz).ceil();
    if span_ns >= u64::MAX as f64 || r.timestamp_ns.checked_add(span_ns as u64).is_none() {
        return Err(format!("timestamp_ns {} + {frames} frames at {} Hz overflows", r.timestamp_ns, r.sample_rate_hz));
    }
    if let Some((i, l)) = r.labels.iter().enumerate().find(|(_, l)| !(-1..=255).contains(*l)) {
        return Err(format!("label {l} at frame {i} (-1 for none, or a class 0 to 255)"));
    }
    Ok(())
}

/// Decodes a message on our topic `k` and checks it.
pub(super) fn decode(k: usize, data: &[u8]) -> Result<SessionMessage, String> {
    let e = |e: serde_json::Error| e.to_string();
    Ok(match k {
        0 => {
            let r: RawChunkMsg = serde_json::from_slice(data).map_err(e)?;
            check_raw(&r)?;
            SessionMessage::Raw(r)
        }
        1 => SessionMessage::Prediction(serde_json::from_slice(data).map_err(e)?),
        2 => SessionMessage::Vote(serde_json::from_slice(data).map_err(e)?),
        3 => SessionMessage::Command(serde_json::from_slice(data).map_err(e)?),
        4 => SessionMessage::Position(serde_json::from_slice(data).map_err(e)?),
        _ => SessionMessage::Event(serde_json::from_slice(data).map_err(e)?),
    })
}
