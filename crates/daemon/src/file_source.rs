//! `source.kind = "file"`: a recorded session (MCAP: recorded by the daemon, written by
//! `emg_hand.write_session`, or imported with `daemon import-csv`) played as the live source,
//! through the whole pipeline and the live view, paced in real time like the simulator
//! (`source.realtime`, [`emg_io::pacing::Paced`]). The session's labels travel with the samples,
//! so the live view and the closing line show the accuracy when it has them.
//!
//! Recorded chunks keep their sequence numbers, so the windows are those of the recording and
//! recorded gaps stay gaps. Timestamps are playback time: the frames played so far, plus one
//! frame per gap, so a recording that began late in a daemon's run plays from its first sample,
//! and a recorded gap (or a crafted jump of years in a file's timestamps or sequence numbers)
//! costs one frame period instead of a wait that would also hold up Ctrl-C. The end of the file
//! ends the stream, and with it the run (the hand goes to its safe state, the summary is
//! printed); with `source.file.loop = true` the session starts again after a one-frame sequence
//! gap (the windower resets, no window spans the seam), forever.
//!
//! A damaged file (a chunk that failed its CRC: see [`emg_io::mcap_io::read_session`]) is
//! refused naming the file and offsets, as `daemon replay` refuses it; so is a session without
//! raw EMG or whose chunks disagree about the shape. The model's channels and rate are checked
//! against the stream's by `run_pipeline`, naming both figures.

use std::convert::Infallible;
use std::path::Path;

use emg_io::mcap_io::{read_session, ReplaySource};
use emg_io::{Chunk, Label, Source, StreamInfo};

use crate::replay::refuse_damaged;

/// A session played from its file, once or in a loop.
#[derive(Debug, Clone)]
pub struct FileSource {
    /// The session's chunks, rewound at the end of each pass of a loop.
    pass: ReplaySource,
    info: StreamInfo,
    desc: emg_io::session_desc::SessionDesc,
    looping: bool,
    /// Added to the recorded sequence numbers in this pass.
    seq_offset: u64,
    /// Where the last chunk delivered ended (sequence number).
    end: Option<u64>,
    /// Playback time in frames: frames delivered, plus one per gap.
    play_frames: u64,
    first_seq: u64,
    passes: u64,
    frames: u64,
}

impl FileSource {
    /// Reads and checks the session at `path`.
    pub fn open(path: &Path, looping: bool) -> anyhow::Result<FileSource> {
        let file = path.display();
        let session = read_session(path)?;
        refuse_damaged(&session, path, "played")?;
        let first = session.raw().find(|r| r.frames > 0).map(|r| r.seq);
        let Some(first_seq) = first else { anyhow::bail!("{file}: the session has no raw EMG (/emg/raw) to play") };
        let desc = emg_io::session_desc::SessionDesc::of(&session).map_err(|e| anyhow::anyhow!("{file}: {e}"))?;
        let original = ReplaySource::from_session(session).map_err(|e| anyhow::anyhow!("{file}: {e}"))?;
        let info = original.info().clone();
        Ok(FileSource { pass: original, info, desc, looping, seq_offset: 0, end: None, play_frames: 0, first_seq, passes: 1, frames: 0 })
    }

    /// What the session says about its stream (its class names, units).
    pub fn desc(&self) -> &emg_io::session_desc::SessionDesc {
        &self.desc
    }

    /// Passes begun (1 on the first).
    pub fn passes(&self) -> u64 {
        self.passes
    }

    /// Frames delivered.
    pub fn frames(&self) -> u64 {
        self.frames
    }
}

impl Source for FileSource {
    type Error = Infallible;

    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, Infallible> {
        loop {
            let Some(c) = self.pass.read(frames, labels)? else {
                let Some(end_seq) = self.end.filter(|_| self.looping) else { return Ok(None) };
                // A file whose sequence numbers end at the top of u64 cannot be played again
                // after itself: the stream ends there (the run stops with the hand safe) rather
                // than wrapping to sequence numbers the pipeline refuses as the past forever.
                let Some(next) = end_seq.checked_add(1) else { return Ok(None) };
                // Again from the start, one frame after the end: a gap, so nothing is bridged.
                self.pass.rewind();
                self.seq_offset = next.saturating_sub(self.first_seq);
                self.passes += 1;
                continue;
            };
            // A pass whose sequence numbers would run past u64 ends the stream, as above.
            let Some(first_seq) = c.first_seq.checked_add(self.seq_offset).filter(|s| s.checked_add(c.frames as u64).is_some()) else { return Ok(None) };
            if self.end.is_some_and(|e| e != first_seq) {
                self.play_frames += 1; // a gap costs one frame of playback time
            }
            let timestamp_ns = (self.play_frames as f64 * self.info.frame_period_ns()).round() as u64;
            self.play_frames += c.frames as u64;
            self.end = Some(first_seq.saturating_add(c.frames as u64));
            self.frames += c.frames as u64;
            return Ok(Some(Chunk { frames: c.frames, first_seq, timestamp_ns }));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use emg_io::session_write::{write_session, WriteOptions};
    use emg_io::{Continuity, SequenceCheck};

    fn tmp(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("emg-daemon-file-source-{}-{name}", std::process::id()))
    }

    fn session(name: &str, frames: usize) -> std::path::PathBuf {
        let p = tmp(name);
        let info = StreamInfo { channels: 2, sample_rate_hz: 2000.0, units: "mV".into() };
        let data: Vec<f32> = (0..frames * 2).map(|i| i as f32).collect();
        let labels: Vec<Label> = (0..frames).map(|i| Some((i / 30) as u8)).collect();
        write_session(&p, &info, &data, &labels, None, &WriteOptions::default()).unwrap();
        p
    }

    fn drain(s: &mut FileSource, max: usize) -> Vec<(Chunk, Vec<f32>, Vec<Label>)> {
        let (mut buf, mut lab) = (vec![0.0; 40], vec![None; 20]);
        let mut out = Vec::new();
        while out.len() < max {
            let Some(c) = s.read(&mut buf, &mut lab).unwrap() else { break };
            out.push((c, buf[..c.frames * 2].to_vec(), lab[..c.frames].to_vec()));
        }
        out
    }

    #[test]
    fn plays_once_with_samples_and_labels_then_ends() {
        let mut s = FileSource::open(&session("once.mcap", 90), false).unwrap();
        assert_eq!((s.info().channels, s.info().sample_rate_hz), (2, 2000.0));
        let got = drain(&mut s, 100);
        assert_eq!(got.iter().map(|(c, ..)| c.frames).sum::<usize>(), 90);
        let data: Vec<f32> = got.iter().flat_map(|(_, d, _)| d.clone()).collect();
        assert_eq!(data, (0..180).map(|i| i as f32).collect::<Vec<_>>());
        let labels: Vec<Label> = got.iter().flat_map(|(.., l)| l.clone()).collect();
        assert_eq!(labels[29..31], [Some(0), Some(1)]);
        assert!(s.read(&mut [0.0; 40], &mut [None; 20]).unwrap().is_none(), "the end stays the end");
    }

    #[test]
    fn loops_after_a_one_frame_gap_with_time_going_on() {
        let mut s = FileSource::open(&session("loop.mcap", 50), true).unwrap();
        let got = drain(&mut s, 9); // 20 + 20 + 10, three times
        assert_eq!(s.passes(), 3);
        let mut check = SequenceCheck::new(s.info());
        let seqs: Vec<(u64, Continuity)> = got.iter().map(|(c, ..)| (c.first_seq, check.check(c))).collect();
        assert_eq!(seqs[2], (40, Continuity::Contiguous));
        assert_eq!(seqs[3], (51, Continuity::Gap { expected_seq: 50, missing: 1 }));
        assert_eq!(seqs[6], (102, Continuity::Gap { expected_seq: 101, missing: 1 }));
        assert!(seqs.iter().all(|(_, c)| !matches!(c, Continuity::Backwards { .. } | Continuity::ClockJump { .. })), "{seqs:?}");
        assert_eq!(got[3].0.timestamp_ns, 51 * 500_000);
        assert_eq!(got[3].1, got[0].1, "the same samples again");
    }

    /// A (crafted) file whose sequence numbers end at the top of u64 plays once and ends when
    /// looped: the next pass could not follow it (it wrapped, in a release build, to sequence
    /// numbers every later stage refused as the past, forever; it panicked in a debug build).
    #[test]
    fn a_file_ending_at_the_last_sequence_number_ends_instead_of_looping() {
        let p = tmp("top.mcap");
        let info = StreamInfo { channels: 2, sample_rate_hz: 2000.0, units: "mV".into() };
        let mut rec = emg_io::mcap_io::Recorder::create(&p, emg_io::mcap_io::Compression::Zstd).unwrap();
        rec.raw(&info, &Chunk { frames: 20, first_seq: u64::MAX - 20, timestamp_ns: 0 }, &[0.5; 40], &[Some(2); 20]).unwrap();
        rec.finish().unwrap();
        let mut s = FileSource::open(&p, true).unwrap();
        let got = drain(&mut s, 10);
        assert_eq!(got.len(), 1, "played once");
        assert_eq!(got[0].0.first_seq, u64::MAX - 20);
        assert!(s.read(&mut [0.0; 40], &mut [None; 20]).unwrap().is_none(), "and ended");
        let _ = std::fs::remove_file(p);
    }

    #[test]
    fn a_recorded_gap_stays_a_gap_but_costs_one_frame_of_playback() {
        let p = tmp("gap.mcap");
        let info = StreamInfo { channels: 2, sample_rate_hz: 2000.0, units: "mV".into() };
        let mut rec = emg_io::mcap_io::Recorder::create(&p, emg_io::mcap_io::Compression::Zstd).unwrap();
        let hour = 3600 * 2000;
        for (seq, ts) in [(100u64, 50_000_000u64), (120, 60_000_000), (120 + hour, 3_600_060_000_000)] {
            rec.raw(&info, &Chunk { frames: 20, first_seq: seq, timestamp_ns: ts }, &[0.5; 40], &[Some(2); 20]).unwrap();
        }
        rec.finish().unwrap();
        let mut s = FileSource::open(&p, false).unwrap();
        let got = drain(&mut s, 10);
        let at: Vec<(u64, u64)> = got.iter().map(|(c, ..)| (c.first_seq, c.timestamp_ns)).collect();
        assert_eq!(at, [(100, 0), (120, 10_000_000), (120 + hour, 20_500_000)], "from 0, and the hour is one frame");
        let t = std::time::Instant::now();
        let mut paced = emg_io::pacing::Paced::new(FileSource::open(&p, false).unwrap());
        while paced.read(&mut [0.0; 40], &mut [None; 20]).unwrap().is_some() {}
        assert!(t.elapsed() < std::time::Duration::from_secs(60), "not an hour: {:?}", t.elapsed());
    }

    #[test]
    fn bad_files_are_refused_naming_the_file() {
        let p = tmp("garbage.mcap");
        std::fs::write(&p, b"not a session").unwrap();
        let e = FileSource::open(&p, false).unwrap_err().to_string();
        assert!(e.contains("garbage.mcap") && e.contains("not an MCAP file"), "{e}");
        let e = FileSource::open(&tmp("missing.mcap"), false).unwrap_err().to_string();
        assert!(e.contains("missing.mcap"), "{e}");
        // A session with events only.
        let p = tmp("empty.mcap");
        let mut rec = emg_io::mcap_io::Recorder::create(&p, emg_io::mcap_io::Compression::Zstd).unwrap();
        rec.event(&emg_io::mcap_io::EventMsg { timestamp_ns: 0, kind: "label".into(), detail: String::new(), label: None }).unwrap();
        rec.finish().unwrap();
        let e = FileSource::open(&p, false).unwrap_err().to_string();
        assert!(e.ends_with("empty.mcap: the session has no raw EMG (/emg/raw) to play"), "{e}");
        // A chunk CRC that fails.
        let p = session("damaged.mcap", 400);
        let mut b = std::fs::read(&p).unwrap();
        let mid = b.len() / 2;
        b[mid] ^= 0xff;
        std::fs::write(&p, &b).unwrap();
        let e = FileSource::open(&p, false).unwrap_err().to_string();
        assert!(e.contains("damaged.mcap: damaged, not played"), "{e}");
    }
}
