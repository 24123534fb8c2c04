//! The daemon's POSIX shared memory (`/dev/shm`, where iceoryx2 keeps every service): who owns
//! its files, whether there is room for them, and what a full `/dev/shm` does at start.
//!
//! iceoryx2 maps its segments and zeroes them as it creates them (services at the claim, ports
//! and their connections as each stage makes them); on a full tmpfs that write is a SIGBUS,
//! which killed a starting daemon with nothing printed (rc 135). The room is checked before the
//! claim, every port is made before the hand is opened (`stage::Gate`), and the run holds a
//! [`SigbusGuard`], whose handler says why in a line and exits with rc 1.

use std::sync::atomic::{AtomicBool, Ordering};

use crate::os::uid;

/// The files in `/dev/shm` whose name `keep` accepts, with owner and mode (not followed
/// through links).
fn dev_shm_files(keep: impl Fn(&str) -> bool) -> Vec<(std::path::PathBuf, u32, u32)> {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let Ok(entries) = std::fs::read_dir("/dev/shm") else { return Vec::new() };
    entries
        .flatten()
        .filter(|e| keep(&e.file_name().to_string_lossy()))
        .filter_map(|e| std::fs::symlink_metadata(e.path()).ok().map(|m| (e.path(), m.uid(), m.permissions().mode() & 0o7777)))
        .collect()
}

/// Checks iceoryx2's POSIX shared-memory files of this user's prefix (`/dev/shm/iox2_emg<uid>_*`):
/// one owned by another user is refused (it could feed or block the daemon), and any with group
/// or other permissions is narrowed to 0600.
pub fn check_shared_memory() -> anyhow::Result<()> {
    use std::os::unix::fs::PermissionsExt;
    let uid = uid();
    let prefix = format!("iox2_emg{uid}_");
    for (path, owner, mode) in dev_shm_files(|n| n.starts_with(&prefix)) {
        if owner != uid {
            anyhow::bail!("shared-memory file {} belongs to uid {owner}, not to this user (uid {uid}): another user may be interfering with the daemon; remove it (as root)", path.display());
        }
        if mode & 0o077 != 0 {
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).map_err(|e| anyhow::anyhow!("narrowing {} to mode 600: {e}", path.display()))?;
        }
    }
    Ok(())
}

/// iceoryx2's node-id segments (`/dev/shm/iox2_*.global_mgmt`): their name is the same for
/// every user and every boot, so another user can create one first.
fn management_segments() -> Vec<(std::path::PathBuf, u32, u32)> {
    dev_shm_files(|n| n.starts_with("iox2_") && n.ends_with(".global_mgmt"))
}

/// Refuses to start on a node-id segment another user owns: they could block every start or
/// feed the node counter. Names the file, its owner and mode.
pub fn check_management_segment() -> anyhow::Result<()> {
    let me = uid();
    if let Some((path, owner, mode)) = management_segments().into_iter().find(|(_, owner, _)| *owner != me) {
        anyhow::bail!(
            "iceoryx2's node-id segment {} belongs to uid {owner} (mode {mode:o}), not to this user (uid {me}): another user created it and can block or disturb every start; remove it (as root) and start again",
            path.display()
        );
    }
    Ok(())
}

/// For an error creating a node: the node-id segments there are, with owner and mode.
pub fn management_segments_note() -> String {
    let segs = management_segments();
    if segs.is_empty() {
        return String::new();
    }
    let list: Vec<String> = segs.iter().map(|(p, owner, mode)| format!("{} (uid {owner}, mode {mode:o})", p.display())).collect();
    format!("; iceoryx2's node-id segments: {}", list.join(", "))
}

/// Room the services of one daemon take in `/dev/shm`, with a margin: measured 3.5 MB for the
/// daemon with its own observer, 0.3 MB more for a separate recorder (DESIGN.md, "What the
/// daemon trusts"); twice that is asked for.
pub const ROOM_BYTES: u64 = 8 << 20;

/// Free and total bytes of the file system at `dir`.
fn free_bytes(dir: &std::path::Path) -> Option<(u64, u64)> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
    // SAFETY: statvfs on a NUL-terminated path into a zeroed struct we own.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(c.as_ptr(), &mut st) } != 0 {
        return None;
    }
    let unit = st.f_frsize as u64;
    Some((st.f_bavail as u64 * unit, st.f_blocks as u64 * unit))
}

/// Refuses to start when `/dev/shm` has less than [`ROOM_BYTES`] free, naming it and the
/// figures (`what`: the daemon, or a recorder).
pub fn check_room(what: &str) -> anyhow::Result<()> {
    let dir = std::path::Path::new("/dev/shm");
    let Some((free, total)) = free_bytes(dir) else { return Ok(()) };
    if free < ROOM_BYTES {
        let mb = |b: u64| b as f64 / 1e6;
        anyhow::bail!(
            "/dev/shm has {:.1} MB free of {:.1} MB; {what} needs about {:.1} MB there for its shared-memory services: free it (df -h /dev/shm; another program may have filled it) and start again",
            mb(free),
            mb(total),
            mb(ROOM_BYTES)
        );
    }
    Ok(())
}

/// Set just before the daemon opens its hand: every port exists by then (`stage::Gate`), so a
/// SIGBUS after it would be a segment this design missed, and the line says so.
static HAND_OPENING: AtomicBool = AtomicBool::new(false);

/// The daemon is about to open its hand.
pub fn hand_opening() {
    HAND_OPENING.store(true, Ordering::SeqCst);
}

extern "C" fn on_sigbus_at_start(_: libc::c_int) {
    const BEFORE: &[u8] = b"Error: SIGBUS: /dev/shm filled up while iceoryx2 created shared memory in it (df -h /dev/shm); the process ends here, it had opened no hand\n";
    const AFTER: &[u8] =
        b"Error: SIGBUS: /dev/shm filled up under shared memory iceoryx2 was writing (df -h /dev/shm), after the hand was opened; the process ends here; `daemon safe-state` relaxes the hand\n";
    let msg = if HAND_OPENING.load(Ordering::SeqCst) { AFTER } else { BEFORE };
    // SAFETY: an atomic load, write(2) and _exit(2) are async-signal-safe.
    unsafe {
        libc::write(2, msg.as_ptr().cast(), msg.len());
        libc::_exit(1);
    }
}

/// While it lives, a SIGBUS (a full `/dev/shm` under iceoryx2's first writes to a segment)
/// ends the process with a line that says so instead of a silent rc 135.
#[derive(Debug)]
pub struct SigbusGuard(libc::sigaction);

impl SigbusGuard {
    /// Installs the handler (after [`crate::os::install_signal_handlers`]).
    pub fn install() -> SigbusGuard {
        // SAFETY: sigaction with a zeroed struct and a handler that only writes and exits; the
        // previous action is kept to be restored.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_sigbus_at_start as *const () as libc::sighandler_t;
            libc::sigemptyset(&mut sa.sa_mask);
            let mut old: libc::sigaction = std::mem::zeroed();
            libc::sigaction(libc::SIGBUS, &sa, &mut old);
            SigbusGuard(old)
        }
    }
}

impl Drop for SigbusGuard {
    fn drop(&mut self) {
        // SAFETY: restores the action saved by `new`.
        unsafe {
            libc::sigaction(libc::SIGBUS, &self.0, std::ptr::null_mut());
        }
    }
}
