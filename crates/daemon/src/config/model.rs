//! `[model]`: the file, the engine's threads, precision and kernel.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The CNN.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Weights file.
    pub path: PathBuf,
    /// Engine threads: `auto` (the default: one on AMX, two elsewhere, see [`Threads`] and
    /// DESIGN.md "Real time on two cores") or a count (1 = no pool).
    pub threads: Threads,
    /// `auto` (bf16 where the CPU has AVX-512: AMX, AVX512_BF16, or bf16 weights on AVX-512F; else f32), `f32`, `bf16` or `int8` (AVX512_VNNI, else AVX2; see DESIGN.md).
    pub precision: Precision,
    /// `auto`, `faer`, `avx2`, `avx512`, `avx512bf16`, `amx`, `avx512vnni` or `avx2int8`; the environment variable `EMG_CNN_KERNEL` steers
    /// `auto` (to compare paths without editing the configuration).
    pub kernel: Kernel,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig { path: default_model_path(), threads: Threads::Auto, precision: Precision(emg_cnn::Precision::Auto), kernel: Kernel(emg_cnn::Kernel::Auto) }
    }
}

impl ModelConfig {
    /// The engine session the daemon runs: one window at a time, `threads = "auto"` resolved
    /// for the kernel this CPU runs and the CPUs the calling thread may use.
    pub fn session_config(&self) -> emg_cnn::SessionConfig {
        let one = emg_cnn::SessionConfig { threads: 1, max_batch: 1, precision: self.precision.0, kernel: self.kernel.0 };
        // A configuration that cannot run keeps one thread; the session refuses it, naming why.
        let kernel = one.resolve().map_or(emg_cnn::Kernel::Auto, |(k, _)| k);
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        emg_cnn::SessionConfig { threads: self.threads.resolve(kernel, cpus), ..one }
    }

    /// Fixes `threads = "auto"` to its count here, from a thread not yet pinned (a pinned
    /// thread sees only its own CPUs): the pipeline does this before it lays its threads out.
    pub fn fix_threads(&mut self) {
        self.threads = Threads::Count(self.session_config().threads);
    }
}

/// How many threads run the engine, as written in the configuration: `"auto"` or a count.
///
/// `Auto` is one thread where the kernel is AMX (a Table I window in 2-6 ms on one core: the
/// engine keeps a core to itself and nothing shares it) and two elsewhere, where one core needs
/// about 9-11 ms a window on AVX-512F, more than the 10 ms hop: the second thread runs on the
/// other core at the lowest real-time priority, below the source, decision and hand stages
/// (DESIGN.md "Real time on two cores"). One thread where the process may use one CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Threads {
    /// Chosen from the kernel and the CPUs (the default).
    Auto,
    /// This many (1..=64).
    Count(usize),
}

impl Threads {
    /// The thread count for a session on `kernel` (resolved, not `Auto`) with `cpus` usable CPUs.
    pub fn resolve(self, kernel: emg_cnn::Kernel, cpus: usize) -> usize {
        match self {
            Threads::Count(n) => n,
            Threads::Auto if kernel == emg_cnn::Kernel::AmxBf16 => 1,
            Threads::Auto => cpus.clamp(1, 2),
        }
    }
}

impl From<usize> for Threads {
    fn from(n: usize) -> Threads {
        Threads::Count(n)
    }
}

impl super::auto::AutoOrCount for Threads {
    const WHAT: &'static str = "a thread count";
    fn from_count(n: Option<usize>) -> Threads {
        n.map_or(Threads::Auto, Threads::Count)
    }
    fn count(self) -> Option<usize> {
        match self {
            Threads::Auto => None,
            Threads::Count(n) => Some(n),
        }
    }
}

impl std::str::FromStr for Threads {
    type Err = String;
    fn from_str(s: &str) -> Result<Threads, String> {
        super::auto::parse(s)
    }
}

impl Serialize for Threads {
    fn serialize<Z: serde::Serializer>(&self, z: Z) -> Result<Z::Ok, Z::Error> {
        super::auto::serialize(*self, z)
    }
}

impl<'de> Deserialize<'de> for Threads {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Threads, D::Error> {
        super::auto::deserialize(d)
    }
}

/// The engine's precision, as written in the configuration (`auto`, `f32`, `bf16`, `int8`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Precision(pub emg_cnn::Precision);

impl TryFrom<String> for Precision {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse().map(Precision)
    }
}

impl From<Precision> for String {
    fn from(p: Precision) -> String {
        match p.0 {
            emg_cnn::Precision::F32 => "f32",
            emg_cnn::Precision::Bf16 => "bf16",
            emg_cnn::Precision::Auto => "auto",
            emg_cnn::Precision::Int8 => "int8",
        }
        .into()
    }
}

/// The engine's kernel, as written in the configuration (`auto`, `faer`, `avx2`, `avx512`, `avx512bf16`, `amx`, `avx512vnni`, `avx2int8`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Kernel(pub emg_cnn::Kernel);

impl TryFrom<String> for Kernel {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse().map(Kernel)
    }
}

impl From<Kernel> for String {
    fn from(k: Kernel) -> String {
        k.0.to_string()
    }
}

/// The shipped model, found relative to the workspace (for `cargo run`) or the current directory.
pub fn default_model_path() -> PathBuf {
    let in_repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/table1-sim.safetensors");
    if in_repo.exists() {
        in_repo
    } else {
        PathBuf::from("models/table1-sim.safetensors")
    }
}
