//! The README's report sections hold exactly the committed reports (run
//! `sim-host readme` after regenerating a report).

use sim_host::readme::sections;
use std::path::Path;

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
