//! Which stream to read, and finding exactly one.

use std::time::Duration;

use super::error::LslError;
use super::ffi::{cstring, Info, InfoPtr, Lsl};

/// Which stream to read: any of name, type and source id (at least one).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct LslQuery {
    /// The stream's name.
    pub name: Option<String>,
    /// The stream's content type (e.g. "EMG").
    pub stream_type: Option<String>,
    /// The stream's source id (unique per device).
    pub source_id: Option<String>,
    /// The host the outlet runs on, as it reports it. Reconnections after a lost stream are
    /// pinned to the first stream's host (and source id, where it has one).
    pub hostname: Option<String>,
}

impl LslQuery {
    fn props(&self) -> Vec<(&'static str, &str)> {
        [("name", &self.name), ("type", &self.stream_type), ("source_id", &self.source_id), ("hostname", &self.hostname)].into_iter().filter_map(|(k, v)| v.as_deref().map(|v| (k, v))).collect()
    }

    /// This query narrowed to `info`'s host, and its source id where it has one: a lost stream
    /// is found again only where it was (another outlet of the same name elsewhere on the
    /// network does not take over the hand).
    pub(super) fn pinned_to(&self, info: &Info) -> LslQuery {
        // A value an XPath predicate cannot quote is not pinned (it would make every
        // reconnection fail); nor is an empty one.
        let usable = |v: String| (!v.is_empty() && !v.contains('\'')).then_some(v);
        LslQuery { source_id: self.source_id.clone().or_else(|| usable(info.source_id())), hostname: self.hostname.clone().or_else(|| usable(info.hostname())), ..self.clone() }
    }
}

impl std::fmt::Display for LslQuery {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p: Vec<String> = self.props().iter().map(|(k, v)| format!("{k} {v:?}")).collect();
        if p.is_empty() {
            f.write_str("no property (name, type or source_id needed)")
        } else {
            f.write_str(&p.join(" and "))
        }
    }
}

/// The streams matching `q` (byprop for one property, an XPath predicate for several), at
/// most 8: returns once `minimum` have answered or `timeout` has passed.
pub(super) fn resolve_all(lsl: Lsl, q: &LslQuery, timeout: Duration, minimum: i32) -> Result<Vec<Info>, LslError> {
    let props = q.props();
    let mut buf: [InfoPtr; 8] = [std::ptr::null_mut(); 8];
    let t = timeout.as_secs_f64();
    let n = match props.as_slice() {
        [] => return Err(LslError::NotFound { query: q.to_string(), timeout_s: 0.0 }),
        [(k, v)] => {
            let (k, v) = (cstring("property", k)?, cstring("property value", v)?);
            // SAFETY: buffer of 8 entries, NUL-terminated strings that outlive the call.
            unsafe { (lsl.api.resolve_byprop)(buf.as_mut_ptr(), buf.len() as u32, k.as_ptr(), v.as_ptr(), minimum, t) }
        }
        _ => {
            let mut pred = String::new();
            for (k, v) in &props {
                if v.contains('\'') {
                    return Err(LslError::BadText { what: "stream property", value: v.to_string() });
                }
                if !pred.is_empty() {
                    pred.push_str(" and ");
                }
                pred.push_str(&format!("{k}='{v}'"));
            }
            let pred = cstring("predicate", &pred)?;
            // SAFETY: as above.
            unsafe { (lsl.api.resolve_bypred)(buf.as_mut_ptr(), buf.len() as u32, pred.as_ptr(), minimum, t) }
        }
    };
    let n = usize::try_from(n).unwrap_or(0).min(buf.len());
    Ok(buf[..n].iter().filter(|p| !p.is_null()).map(|&ptr| Info { lsl, ptr }).collect())
}

/// How long the start waits, after a first stream answered, for a second one matching the same
/// query (LSL resolves in waves of about 0.1-0.5 s).
const AMBIGUITY_WAIT: Duration = Duration::from_secs(1);

/// The one stream matching `q`: none within `timeout` is `Ok(None)`; two or more distinct
/// outlets answering within [`AMBIGUITY_WAIT`] of the first is [`LslError::Ambiguous`].
pub(super) fn resolve_one(lsl: Lsl, q: &LslQuery, timeout: Duration) -> Result<Option<Info>, LslError> {
    let mut first = resolve_all(lsl, q, timeout, 1)?;
    if first.is_empty() {
        return Ok(None);
    }
    let mut all = resolve_all(lsl, q, AMBIGUITY_WAIT, 2)?;
    all.append(&mut first);
    let mut uids: Vec<String> = Vec::new();
    let mut streams: Vec<String> = Vec::new();
    let mut one = None;
    for info in all {
        let uid = info.uid();
        if uids.contains(&uid) {
            continue;
        }
        uids.push(uid);
        streams.push(format!("{} on host {:?}", info.describe(), info.hostname()));
        one.get_or_insert(info);
    }
    if streams.len() > 1 {
        return Err(LslError::Ambiguous { query: q.to_string(), count: streams.len(), streams: streams.join(", ") });
    }
    Ok(one)
}
