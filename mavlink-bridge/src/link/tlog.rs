//! Telemetry logs in the `.tlog` format QGroundControl, MAVProxy and
//! pymavlink write and read: each frame, sent or received, preceded by its
//! wall time as a big-endian `u64` of microseconds since the Unix epoch.
//!
//! A log that cannot be written must not stop a flight: the first write
//! error is kept and reported at the end, and nothing more is written.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// A `.tlog` being written.
#[derive(Debug)]
pub struct Tlog {
    path: PathBuf,
    out: Option<BufWriter<File>>,
    frames: u64,
    error: Option<String>,
}

impl Tlog {
    /// Creates (or truncates) `path`.
    pub fn create(path: &Path) -> io::Result<Self> {
        let file = File::create(path)?;
        Ok(Self {
            path: path.to_path_buf(),
            out: Some(BufWriter::new(file)),
            frames: 0,
            error: None,
        })
    }

    /// Appends one frame stamped `unix_us`.
    pub fn record(&mut self, unix_us: u64, frame: &[u8]) {
        let Some(out) = &mut self.out else { return };
        let written = out
            .write_all(&unix_us.to_be_bytes())
            .and_then(|()| out.write_all(frame));
        match written {
            Ok(()) => self.frames += 1,
            Err(e) => {
                self.error = Some(format!("{}: {e}", self.path.display()));
                self.out = None;
            }
        }
    }

    /// Flushes the file; the frames written, or the first error.
    pub fn finish(&mut self) -> Result<u64, String> {
        if let Some(out) = &mut self.out {
            if let Err(e) = out.flush().and_then(|()| out.get_ref().sync_all()) {
                self.error
                    .get_or_insert(format!("{}: {e}", self.path.display()));
            }
        }
        self.out = None;
        match &self.error {
            Some(e) => Err(e.clone()),
            None => Ok(self.frames),
        }
    }

    /// Where it is written.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_stamped_big_endian() {
        let dir = std::env::temp_dir().join(format!("tlog-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.tlog");
        let mut log = Tlog::create(&path).unwrap();
        log.record(0x0102_0304_0506_0708, &[0xFD, 0x00]);
        assert_eq!(log.finish(), Ok(1));
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes, [1, 2, 3, 4, 5, 6, 7, 8, 0xFD, 0x00]);
        std::fs::remove_dir_all(dir).unwrap();
    }
}
