//! Outlets: the daemon's streams published to LSL.

use super::error::LslError;
use super::ffi::{cstring, Info, Lsl, OutletPtr, XmlPtr, CFT_FLOAT32, LSL_ARGUMENT_ERROR};

/// One channel of an outlet, for its metadata.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelMeta {
    /// Label (e.g. "thumb").
    pub label: String,
    /// Unit (e.g. "normalized", "class").
    pub unit: String,
    /// Type (e.g. "Command").
    pub kind: String,
}

/// What an outlet is.
#[derive(Debug, Clone, PartialEq)]
pub struct OutletSpec {
    /// Stream name.
    pub name: String,
    /// Content type.
    pub stream_type: String,
    /// Source id (stable across restarts, so recorders reconnect).
    pub source_id: String,
    /// Nominal rate (0 = irregular).
    pub nominal_rate_hz: f64,
    /// Channels, with their metadata.
    pub channels: Vec<ChannelMeta>,
    /// Extra `desc` entries (key, value).
    pub meta: Vec<(String, String)>,
}

/// An LSL outlet of float32 samples.
pub struct LslOutlet {
    lsl: Lsl,
    ptr: OutletPtr,
    name: String,
    channels: usize,
}

// SAFETY: liblsl's outlets are thread-safe (pushes are serialised inside).
unsafe impl Send for LslOutlet {}

impl std::fmt::Debug for LslOutlet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LslOutlet").field("name", &self.name).field("channels", &self.channels).finish()
    }
}

impl Drop for LslOutlet {
    fn drop(&mut self) {
        // SAFETY: ptr came from lsl_create_outlet, destroyed once.
        unsafe { (self.lsl.api.destroy_outlet)(self.ptr) }
    }
}

impl LslOutlet {
    /// Creates the outlet with its channel metadata (`desc/channels/channel/{label,unit,type}`)
    /// and the extra entries under `desc`.
    pub fn new(lsl: Lsl, spec: &OutletSpec) -> Result<LslOutlet, LslError> {
        let api = lsl.api;
        let (name, ty, id) = (cstring("outlet name", &spec.name)?, cstring("outlet type", &spec.stream_type)?, cstring("outlet source id", &spec.source_id)?);
        let n = i32::try_from(spec.channels.len()).map_err(|_| LslError::BadText { what: "channel count", value: spec.channels.len().to_string() })?;
        // SAFETY: NUL-terminated strings that outlive the call.
        let info = unsafe { (api.create_streaminfo)(name.as_ptr(), ty.as_ptr(), n, spec.nominal_rate_hz, CFT_FLOAT32, id.as_ptr()) };
        if info.is_null() {
            return Err(LslError::Call { stream: spec.name.clone(), what: "creating the stream info", code: 0 });
        }
        let info = Info { lsl, ptr: info };
        // SAFETY: a valid info; the desc pointer lives as long as the info.
        let desc = unsafe { (api.get_desc)(info.ptr) };
        let child = |parent: XmlPtr, k: &str| -> Result<XmlPtr, LslError> {
            let k = cstring("metadata key", k)?;
            // SAFETY: valid element, NUL-terminated name.
            Ok(unsafe { (api.append_child)(parent, k.as_ptr()) })
        };
        let value = |parent: XmlPtr, k: &str, v: &str| -> Result<(), LslError> {
            let (k, v) = (cstring("metadata key", k)?, cstring("metadata value", v)?);
            // SAFETY: as above.
            unsafe { (api.append_child_value)(parent, k.as_ptr(), v.as_ptr()) };
            Ok(())
        };
        let chans = child(desc, "channels")?;
        for ch in &spec.channels {
            let e = child(chans, "channel")?;
            value(e, "label", &ch.label)?;
            value(e, "unit", &ch.unit)?;
            value(e, "type", &ch.kind)?;
        }
        for (k, v) in &spec.meta {
            value(desc, k, v)?;
        }
        // SAFETY: a valid info (copied by the outlet); one sample per chunk, 10 s buffered.
        let ptr = unsafe { (api.create_outlet)(info.ptr, 1, 10) };
        if ptr.is_null() {
            return Err(LslError::Call { stream: spec.name.clone(), what: "creating the outlet", code: 0 });
        }
        Ok(LslOutlet { lsl, ptr, name: spec.name.clone(), channels: spec.channels.len() })
    }

    /// Pushes one sample stamped `timestamp` (this machine's LSL clock). A sample of the wrong
    /// length is refused without calling liblsl; returns liblsl's error code otherwise.
    pub fn push(&self, sample: &[f32], timestamp: f64) -> Result<(), i32> {
        if sample.len() != self.channels {
            return Err(LSL_ARGUMENT_ERROR);
        }
        // SAFETY: `channels` floats, as the outlet was created with.
        match unsafe { (self.lsl.api.push_sample_ft)(self.ptr, sample.as_ptr(), timestamp) } {
            0 => Ok(()),
            e => Err(e),
        }
    }

    /// The outlet's name.
    pub fn name(&self) -> &str {
        &self.name
    }
}
