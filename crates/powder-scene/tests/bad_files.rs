//! Every file in tests/bad/ is a scene with one thing wrong, said by its first comment,
//! and the part of the message it must give after `# expect: `. Reading it must fail with
//! one line that names the file and the line and column of the mistake.

use powder_scene::Scene;
use std::path::{Path, PathBuf};

fn bad_files() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/bad");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

/// `file:line:column: rest` -> (line, column, rest).
fn located<'a>(msg: &'a str, file: &str) -> Option<(usize, usize, &'a str)> {
    let rest = msg.strip_prefix(file)?.strip_prefix(':')?;
    let (line, rest) = rest.split_once(':')?;
    let (col, rest) = rest.split_once(": ")?;
    Some((line.parse().ok()?, col.parse().ok()?, rest))
}

#[test]
fn every_bad_file_fails_with_a_located_expected_message() {
    let files = bad_files();
    assert!(files.len() >= 20, "only {} bad scene files", files.len());
    let mut failures = Vec::new();
    for path in &files {
        let shown = path.display().to_string();
        let bytes = std::fs::read(path).unwrap();
        let text = String::from_utf8_lossy(&bytes);
        let lines: Vec<&str> = text.lines().collect();
        assert!(
            lines.first().is_some_and(|l| l.starts_with("# Wrong: ")),
            "{shown}: the first line must say what is wrong"
        );
        let expect = lines
            .iter()
            .find_map(|l| l.strip_prefix("# expect: "))
            .unwrap_or_else(|| panic!("{shown}: no `# expect: ` line"));
        let msg = match Scene::from_file(path) {
            Ok(_) => {
                failures.push(format!("{shown}: accepted"));
                continue;
            }
            Err(e) => e.to_string(),
        };
        let Some((line, col, rest)) = located(&msg, &shown) else {
            failures.push(format!("not located: {msg}"));
            continue;
        };
        // The line named is real and not one of the comments above (a default position).
        let pointed = lines.get(line - 1).copied().unwrap_or("");
        if line == 0 || col == 0 || pointed.trim_start().starts_with('#') || pointed.is_empty() {
            failures.push(format!("points at line {line}, `{pointed}`: {msg}"));
        }
        if !rest.contains(expect) || msg.contains('\n') {
            failures.push(format!("expected `{expect}` in one line: {msg}"));
        }
        println!("{msg}");
    }
    assert!(failures.is_empty(), "\n{}", failures.join("\n"));
}
