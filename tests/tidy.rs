//! The repository names only files it has: every path a doc, comment, script or config names
//! (a token that starts at one of the repository's top-level folders, such as
//! `docs/training.md`), every relative Markdown link, and every upper-case Markdown name it
//! cites (a design note's, say) exist. A design note the code relies on must live in the repository, so a reference to one
//! that does not (or to a file since moved or renamed) fails here.
//!
//! A path is looked up from the repository root, from the folder of the file that names it, and
//! from that file's package (the nearest folder above it with a `Cargo.toml` or
//! `pyproject.toml`), so a crate's source can name its own tests as `tests/<name>.rs`.

use std::path::{Path, PathBuf};

use sacmrl_tests::{files_under, repo_root};

/// The top-level folders whose paths are checked, and the top-level files that are scanned.
const TOP_DIRS: &[&str] = &[
    ".ci", "configs", "crates", "deploy", "docs", "examples", "policies", "proto", "python",
    "scripts", "services", "tests",
];
const TOP_FILES: &[&str] = &[
    "README.md",
    "ARCHITECTURE.md",
    "Cargo.toml",
    "docker-compose.yml",
];

/// Text that names paths: sources, docs, configs, scripts (`.ci/run` has no extension).
const SCANNED_EXTENSIONS: &[&str] = &["md", "rs", "toml", "sh", "yml", "yaml", "proto", "py"];

/// Paths that are made, not checked in, and that docs rightly name: the cluster's secrets
/// (written by `scripts/cluster-secrets.sh`, ignored by git).
const GENERATED: &[&str] = &["deploy/k8s/secrets"];

/// A character that can be part of a path token (and of the placeholders that mark a token as a
/// pattern rather than a path: `*`, `<arm>`, `{name}`, `$OUT`).
fn is_path_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || "_./-*<>{}$".contains(c)
}

fn is_pattern(token: &str) -> bool {
    token.contains(['*', '<', '>', '{', '}', '$'])
}

/// Whether `token` is an upper-case Markdown file name (as `README.md` is).
fn is_upper_md(token: &str) -> bool {
    token.strip_suffix(".md").is_some_and(|stem| {
        !stem.is_empty() && stem.chars().all(|c| c.is_ascii_uppercase() || c == '_')
    })
}

/// Every scanned file of the repository, sorted (build outputs and hidden folders skipped).
fn scanned_files(root: &Path) -> Vec<PathBuf> {
    let scanned = |p: &Path| {
        let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
        SCANNED_EXTENSIONS.contains(&ext) || p.ends_with(".ci/run")
    };
    let mut out: Vec<PathBuf> = TOP_FILES.iter().map(|f| root.join(f)).collect();
    for dir in TOP_DIRS {
        out.extend(files_under(&root.join(dir), scanned));
    }
    out.sort();
    out
}

/// The nearest folder at or above `dir` (and below `root`) that holds a package manifest.
fn package_root(root: &Path, dir: &Path) -> Option<PathBuf> {
    let mut d = dir;
    while d != root && d.starts_with(root) {
        if d.join("Cargo.toml").exists() || d.join("pyproject.toml").exists() {
            return Some(d.to_path_buf());
        }
        d = d.parent()?;
    }
    None
}

/// Every scanned file's name (for the check of upper-case Markdown names).
fn all_md_names(files: &[PathBuf]) -> Vec<String> {
    files
        .iter()
        .filter_map(|f| f.file_name().and_then(|n| n.to_str()).map(str::to_string))
        .collect()
}

/// The broken references of one file's `text`, as `what` lines.
fn broken_references(root: &Path, file: &Path, text: &str, md_names: &[String]) -> Vec<String> {
    let dir = file.parent().expect("a file has a folder");
    let package = package_root(root, dir);
    let exists = |rel: &str| {
        let rel = rel.trim_end_matches('/');
        root.join(rel).exists()
            || dir.join(rel).exists()
            || package.as_ref().is_some_and(|p| p.join(rel).exists())
            || GENERATED
                .iter()
                .any(|g| rel == *g || rel.starts_with(&format!("{g}/")))
    };
    let mut broken = Vec::new();
    for (line_no, line) in text.lines().enumerate() {
        let line_no = line_no + 1;
        for token in line.split(|c: char| !is_path_char(c)) {
            let token = token.strip_prefix("./").unwrap_or(token);
            let token = token.trim_end_matches(['.', ',']);
            if token.is_empty() || is_pattern(token) {
                continue;
            }
            if is_upper_md(token) {
                if !md_names.iter().any(|n| n == token) {
                    broken.push(format!(
                        "line {line_no}: `{token}` is not in the repository"
                    ));
                }
                continue;
            }
            let top = token.split('/').next().unwrap_or("");
            if token.contains('/') && TOP_DIRS.contains(&top) && !exists(token) {
                broken.push(format!("line {line_no}: `{token}` does not exist"));
            }
        }
        if file.extension().is_some_and(|e| e == "md") {
            for link in markdown_links(line) {
                if link.contains("://") || link.starts_with("mailto:") || link.starts_with('#') {
                    continue;
                }
                let target = link.split('#').next().unwrap_or("");
                if !target.is_empty() && !dir.join(target).exists() {
                    broken.push(format!("line {line_no}: link `{link}` does not resolve"));
                }
            }
        }
    }
    broken
}

/// The targets of the inline Markdown links `[text](target)` on `line`.
fn markdown_links(line: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut rest = line;
    while let Some(i) = rest.find("](") {
        let after = &rest[i + 2..];
        match after.find(')') {
            Some(j) => {
                let target = after[..j].split_whitespace().next().unwrap_or("");
                out.push(target);
                rest = &after[j..];
            }
            None => break,
        }
    }
    out
}

#[test]
fn every_file_a_doc_or_comment_names_exists() {
    let root = repo_root();
    let files = scanned_files(&root);
    assert!(files.len() > 100, "only {} files scanned", files.len());
    let md_names = all_md_names(&files);
    let mut report = Vec::new();
    for file in &files {
        let Ok(text) = std::fs::read_to_string(file) else {
            continue;
        };
        for what in broken_references(&root, file, &text, &md_names) {
            let rel = file.strip_prefix(&root).unwrap_or(file);
            report.push(format!("{}: {what}", rel.display()));
        }
    }
    assert!(
        report.is_empty(),
        "{} references to files the repository does not have:\n{}",
        report.len(),
        report.join("\n")
    );
}

#[test]
fn the_check_finds_a_missing_design_note_a_moved_file_and_a_dead_link() {
    let root = repo_root();
    let file = root.join("docs/training.md");
    let md_names = all_md_names(&scanned_files(&root));
    // Built from parts, so that this file does not name them itself.
    let text = concat!(
        "as `DESIGN",
        ".md` says; see docs",
        "/no-such-file.md and [this](nowhere.md).\n",
        "Fine: docs/training.md, `configs/presets/*.toml`, [x](evaluation.md#suite), ",
        "runs/anything, <https://example.org/a/b>."
    );
    let broken = broken_references(&root, &file, text, &md_names);
    assert_eq!(broken.len(), 3, "{broken:#?}");
    assert!(
        broken[0].contains(concat!("DESIGN", ".md")),
        "{}",
        broken[0]
    );
    assert!(
        broken[1].contains(concat!("docs", "/no-such-file.md")),
        "{}",
        broken[1]
    );
    assert!(broken[2].contains("nowhere.md"), "{}", broken[2]);
}
