//! The report sections of the README and of every page in `docs/` are the
//! committed reports' tables, pasted by `sim-host readme` and checked by a
//! test, so no figure on a page is typed by hand or left behind by a newer
//! report.
//!
//! A section is `<!-- report: PATH -->` … `<!-- end of report -->`, where
//! PATH is the markdown file (relative to the repository) it holds.

use anyhow::{bail, Context, Result};
use std::path::Path;

const BEGIN: &str = "<!-- report: ";
const BEGIN_CLOSE: &str = " -->";
const END: &str = "<!-- end of report -->";

/// A README section: the report it holds and the text now between the markers.
#[derive(Debug, PartialEq, Eq)]
pub struct Section {
    /// The report file, relative to the repository.
    pub path: String,
    /// What the README holds for it.
    pub body: String,
}

/// The sections of `readme` (its text), in order.
pub fn sections(readme: &str) -> Result<Vec<Section>> {
    let mut out = Vec::new();
    let mut rest = readme;
    while let Some(at) = rest.find(BEGIN) {
        let after = &rest[at + BEGIN.len()..];
        let Some(close) = after.find(BEGIN_CLOSE) else {
            bail!("README: a report marker is not closed with {BEGIN_CLOSE:?}");
        };
        let path = after[..close].trim().to_string();
        let body_start = &after[close + BEGIN_CLOSE.len()..];
        let body_start = body_start.strip_prefix('\n').unwrap_or(body_start);
        let Some(end) = body_start.find(END) else {
            bail!("README: the report section for {path} has no {END:?}");
        };
        out.push(Section {
            path,
            body: body_start[..end].to_string(),
        });
        rest = &body_start[end + END.len()..];
    }
    Ok(out)
}

/// `readme` with every section's body replaced by its report under `root`.
pub fn filled(readme: &str, root: &Path) -> Result<String> {
    let mut out = String::with_capacity(readme.len());
    let mut rest = readme;
    while let Some(at) = rest.find(BEGIN) {
        let after = &rest[at + BEGIN.len()..];
        let close = after.find(BEGIN_CLOSE).with_context(|| {
            format!("README: a report marker is not closed with {BEGIN_CLOSE:?}")
        })?;
        let path = after[..close].trim();
        let report = std::fs::read_to_string(root.join(path))
            .with_context(|| format!("cannot read the report {path}"))?;
        let body_start = &after[close + BEGIN_CLOSE.len()..];
        let end = body_start
            .find(END)
            .with_context(|| format!("README: the report section for {path} has no {END:?}"))?;
        out.push_str(&rest[..at]);
        out.push_str(BEGIN);
        out.push_str(path);
        out.push_str(BEGIN_CLOSE);
        out.push('\n');
        out.push_str(&report);
        if !report.ends_with('\n') {
            out.push('\n');
        }
        out.push_str(END);
        rest = &body_start[end + END.len()..];
    }
    out.push_str(rest);
    Ok(out)
}

/// The report paths of the sections of `readme` whose text is not their
/// report under `root` (empty when the README is current).
pub fn stale_sections(readme: &str, root: &Path) -> Result<Vec<String>> {
    let mut stale = Vec::new();
    for s in sections(readme)? {
        let report = std::fs::read_to_string(root.join(&s.path))
            .with_context(|| format!("cannot read the report {}", s.path))?;
        if s.body != report {
            stale.push(s.path);
        }
    }
    Ok(stale)
}

/// The pages that hold report sections: `README.md` and `docs/*.md`
/// under `root`, in a fixed order.
pub fn pages(root: &Path) -> Result<Vec<std::path::PathBuf>> {
    let mut pages = vec![root.join("README.md")];
    let docs = root.join("docs");
    let mut found: Vec<_> = std::fs::read_dir(&docs)
        .with_context(|| format!("cannot read {}", docs.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    found.sort();
    pages.extend(found);
    Ok(pages)
}

/// Rewrites `readme` from the reports under `root`; how many sections.
pub fn sync(readme: &Path, root: &Path) -> Result<usize> {
    let text = std::fs::read_to_string(readme)
        .with_context(|| format!("cannot read {}", readme.display()))?;
    let updated = filled(&text, root)?;
    crate::output::write_text(readme, &updated)?;
    Ok(sections(&updated)?.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_section_is_replaced_by_its_report_and_nothing_else_moves() {
        let dir = std::env::temp_dir().join(format!("readme-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("t.md"), "| a |\n").unwrap();
        let readme = "intro\n<!-- report: t.md -->\nold\n<!-- end of report -->\ntail\n";
        let out = filled(readme, &dir).unwrap();
        assert_eq!(
            out,
            "intro\n<!-- report: t.md -->\n| a |\n<!-- end of report -->\ntail\n"
        );
        let s = sections(&out).unwrap();
        assert_eq!(
            s,
            vec![Section {
                path: "t.md".into(),
                body: "| a |\n".into()
            }]
        );
        assert!(filled("<!-- report: missing.md -->\n<!-- end of report -->", &dir).is_err());
        assert!(sections("<!-- report: t.md -->\nno end").is_err());
        std::fs::remove_dir_all(dir).unwrap();
    }
}
