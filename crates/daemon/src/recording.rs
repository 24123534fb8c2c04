//! The recording of a run (`--record`, `daemon record`): opened and checked before the hand is
//! opened, and written so that a failure (disk full, EIO) ends the recording, not hand control.

use std::path::{Path, PathBuf};

use anyhow::Context;
use emg_io::mcap_io::{Compression, McapIoError, Recorder};

/// What a failed write ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnFailure {
    /// The recording only: the run goes on (a daemon driving a hand).
    StopRecording,
    /// The whole run (`daemon record`, whose only job is the file).
    StopRun,
}

/// An open recording.
#[derive(Debug)]
pub struct Recording {
    rec: Option<Recorder>,
    path: PathBuf,
    on_failure: OnFailure,
    failed: Option<String>,
}

/// Whether two paths name the same file (device and inode), for files that exist.
fn same_file(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

impl Recording {
    /// Creates `path` and writes its header through to the file, so that a path that cannot be
    /// written is refused now. An existing file is refused unless `overwrite`, and any of the
    /// files the run reads (`keep`: the model, the look-up table) always.
    pub fn create(path: &Path, overwrite: bool, keep: &[&Path], on_failure: OnFailure) -> anyhow::Result<Recording> {
        let shown = path.display();
        if let Some(k) = keep.iter().find(|k| same_file(path, k)) {
            anyhow::bail!("recording to {shown}: that is {}, which this run reads; record to another file", k.display());
        }
        match std::fs::metadata(path) {
            Ok(m) if m.is_dir() => anyhow::bail!("recording to {shown}: it is a directory; give a file path (e.g. {shown}/session.mcap)"),
            Ok(m) if !m.is_file() => anyhow::bail!("recording to {shown}: it is not a regular file (a device, FIFO or socket)"),
            Ok(_) if !overwrite => anyhow::bail!("recording to {shown}: the file exists; pass --overwrite to replace it"),
            _ => {}
        }
        let mut rec = Recorder::create(path, Compression::Zstd).with_context(|| format!("recording to {shown}"))?;
        rec.flush().with_context(|| format!("recording to {shown}: writing its header"))?;
        Ok(Recording { rec: Some(rec), path: path.to_path_buf(), on_failure, failed: None })
    }

    /// Writes through `f`. A failure ends the recording (the file stays readable up to its last
    /// complete chunk) and is said once; with [`OnFailure::StopRun`] it is returned.
    pub fn write(&mut self, f: impl FnOnce(&mut Recorder) -> Result<(), McapIoError>) -> anyhow::Result<()> {
        let Some(rec) = self.rec.as_mut() else { return Ok(()) };
        let Err(e) = f(rec) else { return Ok(()) };
        self.abandon();
        match self.on_failure {
            OnFailure::StopRun => Err(anyhow::Error::new(e).context("recording failed")),
            OnFailure::StopRecording => {
                log::error!("recording to {} stopped: {e}; the hand stays under control, the file reads up to its last complete chunk", self.path.display());
                self.failed = Some(e.to_string());
                Ok(())
            }
        }
    }

    /// Drops the writer without finishing it (its drop tries to finish; a panic there would be
    /// the `mcap` crate's, caught so that it cannot end the run).
    fn abandon(&mut self) {
        if let Some(rec) = self.rec.take() {
            let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || drop(rec)));
        }
    }

    /// Finishes the file; returns why the recording stopped early, if it did.
    pub fn finish(mut self) -> anyhow::Result<Option<String>> {
        if let Some(rec) = self.rec.take() {
            if let Err(e) = rec.finish() {
                if self.on_failure == OnFailure::StopRun {
                    return Err(anyhow::Error::new(e).context("finishing the recording"));
                }
                log::error!("recording to {}: finishing it failed: {e}; the file reads up to its last complete chunk", self.path.display());
                self.failed = Some(e.to_string());
            }
        }
        Ok(self.failed.take())
    }
}
