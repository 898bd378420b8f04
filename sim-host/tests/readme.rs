//! The README's report sections hold exactly the committed reports (run
//! `sim-host readme` after regenerating a report).

use sim_host::report::readme::{pages, sections, stale_sections};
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
fn the_report_sections_of_every_page_match_the_committed_reports() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let pages = pages(&root).unwrap();
    assert!(pages.len() >= 6, "{pages:?}");
    let mut total = 0;
    for page in pages {
        let text = std::fs::read_to_string(&page).unwrap();
        for s in sections(&text).unwrap() {
            total += 1;
            let report = std::fs::read_to_string(root.join(&s.path))
                .unwrap_or_else(|e| panic!("{}: {e}", s.path));
            assert_eq!(
                s.body,
                report,
                "{}'s section for {} is not the committed report: run `cargo run --release -p sim-host -- readme`",
                page.display(),
                s.path
            );
        }
    }
    assert!(total >= 18, "{total} report sections");
}

/// Phrases that belong to the project's history (the git log), not to a
/// user's or a designer's page.
const HISTORY_PHRASES: [&str; 10] = [
    "this round",
    "previous round",
    "first round",
    "next round",
    "this stop",
    "last stop",
    "first cut",
    "this session",
    "last session",
    "round's",
];

/// The history words in `text`: the phrases above, "issue N" and
/// "commit" followed by a hash.
fn history_words(text: &str) -> Vec<String> {
    let lower = text.to_lowercase();
    let mut found: Vec<String> = HISTORY_PHRASES
        .iter()
        .filter(|p| lower.contains(*p))
        .map(|p| p.to_string())
        .collect();
    for (word, next) in [("issue ", 1usize), ("commit ", 7)] {
        for (at, _) in lower.match_indices(word) {
            let tail = &lower[at + word.len()..];
            let run = tail.chars().take_while(|c| c.is_ascii_hexdigit()).count();
            let numbered = if next == 1 {
                tail.starts_with(|c: char| c.is_ascii_digit())
            } else {
                run >= next
            };
            if numbered {
                found.push(lower[at..(at + word.len() + run.max(1)).min(lower.len())].to_string());
            }
        }
    }
    found
}

#[test]
fn the_pages_hold_no_history_words() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut pages = vec![root.join("README.md"), root.join("ARCHITECTURE.md")];
    for dir in ["reports", "docs"] {
        let Ok(entries) = std::fs::read_dir(root.join(dir)) else {
            continue;
        };
        for e in entries.flatten() {
            let path = e.path();
            let nested = std::fs::read_dir(&path).into_iter().flatten().flatten();
            pages.extend(nested.map(|n| n.path()));
            pages.push(path);
        }
    }
    for page in pages
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
    {
        let text = std::fs::read_to_string(page).unwrap();
        let words = history_words(&text);
        assert!(words.is_empty(), "{}: {words:?}", page.display());
    }
}

#[test]
fn the_history_check_catches_what_it_names() {
    assert_eq!(history_words("as in issue 14's table"), ["issue 14"]);
    assert_eq!(history_words("(commit fefbb5f)"), ["commit fefbb5f"]);
    assert_eq!(history_words("the first cut"), ["first cut"]);
    assert!(history_words("an issue with the link; commit to it").is_empty());
}
