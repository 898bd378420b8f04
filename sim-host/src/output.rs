//! Writing results so that no file is ever half-written: each file goes to
//! a temporary name beside its destination and is renamed into place once
//! complete (a rename within one directory is atomic on POSIX file systems).

use anyhow::{Context, Result};
use std::io::Write;
use std::path::Path;

/// Writes `path` through `fill`, atomically.
pub fn write_atomic(path: &Path, fill: impl FnOnce(&mut dyn Write) -> Result<()>) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let partial = path.with_extension(match path.extension() {
        Some(ext) => format!("{}.partial", ext.to_string_lossy()),
        None => "partial".into(),
    });
    let result = (|| {
        let file = std::fs::File::create(&partial)
            .with_context(|| format!("cannot create {}", partial.display()))?;
        let mut writer = std::io::BufWriter::new(file);
        fill(&mut writer)?;
        let file = writer.into_inner().context("flushing")?;
        file.sync_all().context("syncing")?;
        std::fs::rename(&partial, path)
            .with_context(|| format!("cannot rename {} to {}", partial.display(), path.display()))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&partial);
    }
    result
}

/// Writes `text` to `path`, atomically.
pub fn write_text(path: &Path, text: &str) -> Result<()> {
    write_atomic(path, |w| Ok(w.write_all(text.as_bytes())?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_neither_file_nor_partial() {
        let dir = std::env::temp_dir().join(format!("sim-host-output-{}", std::process::id()));
        let path = dir.join("result.json");
        let failed = write_atomic(&path, |w| {
            w.write_all(b"{\"half\":")?;
            anyhow::bail!("interrupted")
        });
        assert!(failed.is_err());
        assert!(!path.exists());
        assert!(!dir.join("result.json.partial").exists());
        write_text(&path, "{}").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "{}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
