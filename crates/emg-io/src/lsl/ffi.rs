//! liblsl loaded at run time: the C functions the daemon uses, stream infos and inlets owned by us.

use std::ffi::{c_char, c_ulong, c_void, CStr, CString, OsString};
use std::path::{Path, PathBuf};

use super::error::LslError;

/// The environment variable naming a liblsl to load (after the configured path).
pub const LIBLSL_ENV: &str = "EMG_HAND_LIBLSL";

/// Library names tried when neither a path nor the environment variable is given.
pub const USUAL_NAMES: [&str; 2] = ["liblsl.so", "liblsl.so.2"];

pub(super) const CFT_FLOAT32: i32 = 1;
const CFT_DOUBLE64: i32 = 2;
pub(super) const LSL_TIMEOUT_ERROR: i32 = -1;
pub(super) const LSL_LOST_ERROR: i32 = -2;
pub(super) const LSL_ARGUMENT_ERROR: i32 = -3;

pub(super) type InfoPtr = *mut c_void;
type InletPtr = *mut c_void;
pub(super) type OutletPtr = *mut c_void;
pub(super) type XmlPtr = *mut c_void;

macro_rules! api {
    ($($field:ident : $sym:literal => fn($($arg:ty),*) $(-> $ret:ty)?;)*) => {
        /// The liblsl functions the daemon uses (resolved once, the library never unloaded:
        /// liblsl keeps background threads that must not outlive its code).
        pub(super) struct Api {
            library: String,
            $(pub(super) $field: unsafe extern "C" fn($($arg),*) $(-> $ret)?,)*
        }

        impl Api {
            fn resolve(lib: &'static libloading::Library, library: String) -> Result<Api, LslError> {
                Ok(Api {
                    $($field: {
                        // SAFETY: the symbol's type is the C API's declaration (lsl_c.h, liblsl
                        // 1.14-1.18); the library is leaked, so the pointer stays valid.
                        let s = unsafe { lib.get::<unsafe extern "C" fn($($arg),*) $(-> $ret)?>(concat!($sym, "\0").as_bytes()) };
                        *s.map_err(|e| LslError::Symbol { library: library.clone(), symbol: $sym, reason: e.to_string() })?
                    },)*
                    library,
                })
            }
        }
    };
}

api! {
    library_version: "lsl_library_version" => fn() -> i32;
    local_clock: "lsl_local_clock" => fn() -> f64;
    resolve_byprop: "lsl_resolve_byprop" => fn(*mut InfoPtr, u32, *const c_char, *const c_char, i32, f64) -> i32;
    resolve_bypred: "lsl_resolve_bypred" => fn(*mut InfoPtr, u32, *const c_char, i32, f64) -> i32;
    create_streaminfo: "lsl_create_streaminfo" => fn(*const c_char, *const c_char, i32, f64, i32, *const c_char) -> InfoPtr;
    destroy_streaminfo: "lsl_destroy_streaminfo" => fn(InfoPtr);
    get_name: "lsl_get_name" => fn(InfoPtr) -> *const c_char;
    get_source_id: "lsl_get_source_id" => fn(InfoPtr) -> *const c_char;
    get_hostname: "lsl_get_hostname" => fn(InfoPtr) -> *const c_char;
    get_uid: "lsl_get_uid" => fn(InfoPtr) -> *const c_char;
    get_channel_count: "lsl_get_channel_count" => fn(InfoPtr) -> i32;
    get_nominal_srate: "lsl_get_nominal_srate" => fn(InfoPtr) -> f64;
    get_channel_format: "lsl_get_channel_format" => fn(InfoPtr) -> i32;
    get_desc: "lsl_get_desc" => fn(InfoPtr) -> XmlPtr;
    append_child: "lsl_append_child" => fn(XmlPtr, *const c_char) -> XmlPtr;
    append_child_value: "lsl_append_child_value" => fn(XmlPtr, *const c_char, *const c_char) -> XmlPtr;
    create_inlet: "lsl_create_inlet" => fn(InfoPtr, i32, i32, i32) -> InletPtr;
    destroy_inlet: "lsl_destroy_inlet" => fn(InletPtr);
    open_stream: "lsl_open_stream" => fn(InletPtr, f64, *mut i32);
    get_fullinfo: "lsl_get_fullinfo" => fn(InletPtr, f64, *mut i32) -> InfoPtr;
    time_correction: "lsl_time_correction" => fn(InletPtr, f64, *mut i32) -> f64;
    inlet_flush: "lsl_inlet_flush" => fn(InletPtr) -> u32;
    pull_chunk_f: "lsl_pull_chunk_f" => fn(InletPtr, *mut f32, *mut f64, c_ulong, c_ulong, f64, *mut i32) -> c_ulong;
    create_outlet: "lsl_create_outlet" => fn(InfoPtr, i32, i32) -> OutletPtr;
    destroy_outlet: "lsl_destroy_outlet" => fn(OutletPtr);
    push_sample_ft: "lsl_push_sample_ft" => fn(OutletPtr, *const f32, f64) -> i32;
}

/// A loaded liblsl (cheap to copy; the library stays loaded for the life of the process).
#[derive(Clone, Copy)]
pub struct Lsl {
    pub(super) api: &'static Api,
}

impl std::fmt::Debug for Lsl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Lsl({})", self.api.library)
    }
}

impl Lsl {
    /// Loads liblsl: from `configured` if given, else from the environment value `env` (the
    /// caller passes `std::env::var_os(LIBLSL_ENV)`), else from [`USUAL_NAMES`] through the
    /// dynamic loader's search path. A configured path or environment value that fails is an
    /// error (no silent fall-back to another library); the error lists what was tried.
    pub fn load(configured: Option<&Path>, env: Option<OsString>) -> Result<Lsl, LslError> {
        let candidates: Vec<(String, PathBuf)> = match (configured, env.filter(|e| !e.is_empty())) {
            (Some(p), _) => vec![(format!("lsl.library = {}", p.display()), p.to_path_buf())],
            (None, Some(e)) => vec![(format!("{LIBLSL_ENV}={}", Path::new(&e).display()), PathBuf::from(e))],
            (None, None) => USUAL_NAMES.iter().map(|n| (format!("{n} (the loader's search path)"), PathBuf::from(n))).collect(),
        };
        let mut tried = Vec::new();
        for (label, path) in candidates {
            // SAFETY: loading a shared library runs its initialisers; liblsl's are plain C++
            // static constructors.
            match unsafe { libloading::Library::new(&path) } {
                Ok(lib) => {
                    let lib: &'static libloading::Library = Box::leak(Box::new(lib));
                    let api = Api::resolve(lib, path.display().to_string())?;
                    return Ok(Lsl { api: Box::leak(Box::new(api)) });
                }
                Err(e) => tried.push(format!("{label}: {e}")),
            }
        }
        Err(LslError::LibraryNotFound { tried: tried.join("; ") })
    }

    /// The library loaded.
    pub fn library(&self) -> &str {
        &self.api.library
    }

    /// liblsl's version, e.g. 118 for 1.18.
    pub fn version(&self) -> i32 {
        // SAFETY: no arguments.
        unsafe { (self.api.library_version)() }
    }

    /// This machine's LSL clock, seconds (what outlets stamp samples with).
    pub fn local_clock(&self) -> f64 {
        // SAFETY: no arguments.
        unsafe { (self.api.local_clock)() }
    }
}

pub(super) fn cstring(what: &'static str, s: &str) -> Result<CString, LslError> {
    CString::new(s).map_err(|_| LslError::BadText { what, value: s.to_string() })
}

/// A stream info owned by us (destroyed on drop).
pub(super) struct Info {
    pub(super) lsl: Lsl,
    pub(super) ptr: InfoPtr,
}

impl Drop for Info {
    fn drop(&mut self) {
        // SAFETY: ptr came from liblsl and is destroyed once.
        unsafe { (self.lsl.api.destroy_streaminfo)(self.ptr) }
    }
}

pub(super) fn text(p: *const c_char) -> String {
    if p.is_null() {
        return String::new();
    }
    // SAFETY: liblsl returns NUL-terminated strings that live as long as the info.
    unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
}

impl Info {
    /// The host the outlet runs on, as it reports it.
    pub(super) fn hostname(&self) -> String {
        // SAFETY: a valid info.
        text(unsafe { (self.lsl.api.get_hostname)(self.ptr) })
    }

    /// The source id ("" for none).
    pub(super) fn source_id(&self) -> String {
        // SAFETY: a valid info.
        text(unsafe { (self.lsl.api.get_source_id)(self.ptr) })
    }

    /// The outlet's unique id (new each time an outlet is created).
    pub(super) fn uid(&self) -> String {
        // SAFETY: a valid info.
        text(unsafe { (self.lsl.api.get_uid)(self.ptr) })
    }

    pub(super) fn describe(&self) -> String {
        // SAFETY: a valid info.
        let (name, id) = unsafe { (text((self.lsl.api.get_name)(self.ptr)), text((self.lsl.api.get_source_id)(self.ptr))) };
        if id.is_empty() {
            format!("{name:?}")
        } else {
            format!("{name:?} (source id {id:?})")
        }
    }

    /// Channel count, format and nominal rate against what the model needs.
    pub(super) fn check(&self, channels: usize, rate: f64) -> Result<(), LslError> {
        // SAFETY: a valid info.
        let (n, fmt, srate) = unsafe { ((self.lsl.api.get_channel_count)(self.ptr), (self.lsl.api.get_channel_format)(self.ptr), (self.lsl.api.get_nominal_srate)(self.ptr)) };
        if i64::from(n) != channels as i64 {
            return Err(LslError::ChannelCount { stream: self.describe(), found: i64::from(n), expected: channels });
        }
        if fmt != CFT_FLOAT32 && fmt != CFT_DOUBLE64 {
            let found = match fmt {
                3 => "string",
                4 => "int32",
                5 => "int16",
                6 => "int8",
                7 => "int64",
                _ => "undefined-format",
            };
            return Err(LslError::Format { stream: self.describe(), found });
        }
        if srate.to_bits() != rate.to_bits() {
            return Err(LslError::SampleRate { stream: self.describe(), found: srate, expected: rate });
        }
        Ok(())
    }
}

/// An inlet owned by us.
pub(super) struct Inlet {
    pub(super) lsl: Lsl,
    pub(super) ptr: InletPtr,
}

// SAFETY: an inlet is used from one thread at a time (the owner's); liblsl's objects are not
// tied to the thread that created them.
unsafe impl Send for Inlet {}

impl Drop for Inlet {
    fn drop(&mut self) {
        // SAFETY: ptr came from lsl_create_inlet, destroyed once.
        unsafe { (self.lsl.api.destroy_inlet)(self.ptr) }
    }
}
