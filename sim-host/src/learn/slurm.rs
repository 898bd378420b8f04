//! A sweep as Slurm job arrays: one array per level of the cells'
//! dependencies (the cells that start from nothing, then the curriculum
//! cells that start from them, …), each level `afterok` the one before.
//! Every task runs `sim-host sweep run --cell $SLURM_ARRAY_TASK_ID`, which
//! skips a finished cell and continues a stopped one exactly: an array can
//! be resubmitted as it is.

use crate::learn::sweep::Manifest;
use std::fmt::Write;
use std::path::Path;

/// What the scripts ask of the scheduler.
#[derive(Clone, Debug, PartialEq)]
pub struct Resources {
    /// Partition (`--partition`); the cluster's default when `None`.
    pub partition: Option<String>,
    /// Time limit of one cell (`--time`, Slurm's format).
    pub time: String,
    /// Cores of one cell (`--cpus-per-task`); training takes as many
    /// threads (any number gives the same bytes).
    pub cpus_per_task: u32,
}

/// One job array.
#[derive(Clone, Debug, PartialEq)]
pub struct ArrayScript {
    /// Level of dependency: 0 for cells that start from nothing.
    pub level: usize,
    /// The cells, as Slurm's `--array` list (`0-5,9-10`).
    pub array: String,
    /// The batch script.
    pub text: String,
}

/// Each cell's level: 0 without sources, else one more than its sources'.
pub fn levels(manifest: &Manifest) -> Vec<usize> {
    let mut levels: Vec<usize> = Vec::with_capacity(manifest.cells.len());
    for cell in &manifest.cells {
        // A manifest lists sources before the cells that start from them.
        let level = cell
            .after
            .iter()
            .filter_map(|&a| levels.get(a))
            .map(|l| l + 1)
            .max()
            .unwrap_or(0);
        levels.push(level);
    }
    levels
}

/// `ids` (ascending) as Slurm's array list: runs of consecutive ids as
/// `a-b`, joined by commas.
pub fn array_list(ids: &[usize]) -> String {
    let mut runs: Vec<(usize, usize)> = Vec::new();
    for &id in ids {
        match runs.last_mut() {
            Some((_, end)) if *end + 1 == id => *end = id,
            _ => runs.push((id, id)),
        }
    }
    let parts: Vec<String> = runs
        .iter()
        .map(|&(a, b)| {
            if a == b {
                a.to_string()
            } else {
                format!("{a}-{b}")
            }
        })
        .collect();
    parts.join(",")
}

/// The arrays of `manifest` (at `manifest_path`, absolute) running `exe`
/// (absolute), one per level, in order.
pub fn array_scripts(
    manifest_path: &Path,
    manifest: &Manifest,
    exe: &Path,
    resources: &Resources,
) -> Vec<ArrayScript> {
    let levels = levels(manifest);
    let deepest = levels.iter().copied().max();
    let logs = manifest_path
        .parent()
        .unwrap_or(Path::new("."))
        .join("slurm");
    (0..deepest.map_or(0, |d| d + 1))
        .map(|level| {
            let ids: Vec<usize> = (0..levels.len()).filter(|&i| levels[i] == level).collect();
            let array = array_list(&ids);
            let mut text = String::from("#!/bin/bash\n");
            let mut directive = |line: String| {
                let _ = writeln!(text, "#SBATCH {line}");
            };
            directive(format!("--job-name=tfddqn-level{level}"));
            directive(format!("--array={array}"));
            if let Some(p) = &resources.partition {
                directive(format!("--partition={p}"));
            }
            directive(format!("--time={}", resources.time));
            directive("--ntasks=1".into());
            directive(format!("--cpus-per-task={}", resources.cpus_per_task));
            directive(format!(
                "--output={}/level{level}-%A_%a.log",
                logs.display()
            ));
            let _ = writeln!(
                text,
                "exec {} sweep run --manifest {} --cell \"$SLURM_ARRAY_TASK_ID\"",
                shell_word(&exe.to_string_lossy()),
                shell_word(&manifest_path.to_string_lossy())
            );
            ArrayScript { level, array, text }
        })
        .collect()
}

/// `s` quoted for the shell when it needs to be.
fn shell_word(s: &str) -> String {
    let plain = s
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || "/._-+=:,".contains(c));
    if plain && !s.is_empty() {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::sweep::paper_plan;

    #[test]
    fn the_paper_plan_is_two_arrays_the_second_after_the_first() {
        let dir = Path::new("/data/sweeps/paper");
        let m = paper_plan(dir, &[1, 2, 3], 250, 150, 100, None);
        let resources = Resources {
            partition: Some("cpu".into()),
            time: "02:00:00".into(),
            cpus_per_task: 2,
        };
        let scripts = array_scripts(
            &dir.join("manifest.json"),
            &m,
            Path::new("/opt/bin/sim-host"),
            &resources,
        );
        assert_eq!(scripts.len(), 2);
        // Per seed's block of 11: 0–5 and 9–10 from scratch, 6–8 the curriculum.
        assert_eq!(scripts[0].array, "0-5,9-16,20-27,31-32");
        assert_eq!(scripts[1].array, "6-8,17-19,28-30");
        assert!(scripts[1].text.contains("#SBATCH --partition=cpu\n"));
        assert!(scripts[0].text.contains("#SBATCH --cpus-per-task=2\n"));
        assert!(scripts[0].text.ends_with(
            "exec /opt/bin/sim-host sweep run --manifest /data/sweeps/paper/manifest.json --cell \"$SLURM_ARRAY_TASK_ID\"\n"
        ));
    }

    #[test]
    fn array_lists_join_runs_and_words_are_quoted_when_needed() {
        assert_eq!(array_list(&[0, 1, 2, 4, 6, 7]), "0-2,4,6-7");
        assert_eq!(array_list(&[]), "");
        assert_eq!(shell_word("/a b/it's"), r"'/a b/it'\''s'");
        assert_eq!(shell_word("/plain/path.json"), "/plain/path.json");
    }
}
