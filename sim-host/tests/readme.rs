//! The README's report sections hold exactly the committed reports (run
//! `sim-host readme` after regenerating a report).

use sim_host::report::readme::{sections, stale_sections};
use sim_host::report::readme_tables::{compose_all, TABLE_DIR};
use std::path::Path;

#[test]
fn the_composed_tables_match_the_committed_evaluations() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for table in compose_all(&root).unwrap() {
        let path = root.join(TABLE_DIR).join(table.name);
        let committed =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(
            committed, table.text,
            "{} is not what the evaluations give: run `cargo run --release -p sim-host -- readme`",
            table.name
        );
    }
}

/// The check itself fails on an edited figure, and names the section.
#[test]
fn an_edited_figure_fails_the_check() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    assert_eq!(
        stale_sections(&readme, &root).unwrap(),
        Vec::<String>::new()
    );
    for section in sections(&readme).unwrap() {
        let start = readme
            .find(&format!("<!-- report: {} -->", section.path))
            .unwrap();
        let digit = start
            + readme[start..]
                .find(|c: char| c.is_ascii_digit() && c != '0')
                .unwrap();
        let mut edited = readme.clone();
        let replacement = if &readme[digit..=digit] == "9" {
            "8"
        } else {
            "9"
        };
        edited.replace_range(digit..=digit, replacement);
        if sections(&edited).unwrap() == sections(&readme).unwrap() {
            continue; // the digit was in the marker's path
        }
        assert_eq!(stale_sections(&edited, &root).unwrap(), vec![section.path]);
    }
}

#[test]
fn the_readme_report_sections_match_the_committed_reports() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let found = sections(&readme).unwrap();
    assert!(found.len() >= 2, "{found:?}");
    for s in found {
        let report = std::fs::read_to_string(root.join(&s.path))
            .unwrap_or_else(|e| panic!("{}: {e}", s.path));
        assert_eq!(
            s.body, report,
            "README's section for {} is not the committed report: run `cargo run --release -p sim-host -- readme`",
            s.path
        );
    }
}
