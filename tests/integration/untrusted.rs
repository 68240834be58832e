//! Untrusted names and paths at the process boundary: hostile participant
//! ids and trial paths are refused before anything is written; hostile
//! position names and output directory names reach the report page and its
//! CSV tables only as text (no element or attribute the page did not write,
//! no formula cell), and Chromium runs no script but the page's own.

use std::path::{Path, PathBuf};

use crate::common;

use crate::common::{code, run, stderr};

fn s(p: &Path) -> String {
    p.to_str().expect("utf-8").to_string()
}

/// A tiny generated dataset: one participant (A), two learning trials and
/// one irregular test trial.
fn tiny(dir: &Path) -> PathBuf {
    common::synth_tiny(dir, 3, 2, 1)
}

fn edit(path: &Path, from: &str, to: &str) {
    let t = std::fs::read_to_string(path).expect("read");
    assert!(t.contains(from), "{} has no {from:?}", path.display());
    std::fs::write(path, t.replace(from, to)).expect("write");
}

/// Every file and directory under `dir`.
fn tree(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd {
            let p = e.expect("entry").path();
            out.push(p.clone());
            if p.is_dir() && !p.is_symlink() {
                stack.push(p);
            }
        }
    }
    out.sort();
    out
}

#[test]
fn hostile_participant_ids_are_refused_before_anything_is_written() {
    for id in [
        "../../escapeB",
        "A\\\" onmouseover=\\\"alert(1)",
        "A/B",
        "..",
    ] {
        let d = tempfile::tempdir().expect("tmp");
        let data = tiny(d.path());
        let manifest = data.join("manifest.toml");
        edit(
            &manifest,
            "participant = \"A\"",
            &format!("participant = \"{id}\""),
        );
        let r = d.path().join("R");
        let out = r.join("x/y");
        let o = run(&["run", &s(&data), "--out", &s(&out)]);
        let e = stderr(&o);
        assert_eq!(code(&o), 1, "{id}: {e}");
        assert!(
            e.contains("manifest.toml") && e.contains("line ") && e.contains("[A-Za-z0-9_-]{1,64}"),
            "{id}: the error names the file, the line and the rule: {e}"
        );
        assert!(tree(&r).is_empty(), "{id}: wrote {:?}", tree(&r));
        assert!(
            !d.path().join("escapeB").exists() && !r.join("escapeB").exists(),
            "{id}: escaped the output directory"
        );
        // `learn` and `inspect` read the same manifest and refuse it too.
        let o = run(&["learn", &s(&data), "--out", &s(&out)]);
        assert_eq!(code(&o), 1, "{id}: {}", stderr(&o));
        assert!(tree(&r).is_empty());
    }
}

#[test]
fn trial_paths_leaving_the_dataset_are_refused_unless_allowed() {
    let d = tempfile::tempdir().expect("tmp");
    let data = tiny(d.path());
    // A copy of a trial outside the dataset, reached three ways.
    let outside = d.path().join("elsewhere");
    std::fs::create_dir_all(&outside).expect("mkdir");
    let bag = data.join("A/trial_01");
    let copy = outside.join("trial_01");
    std::fs::create_dir_all(&copy).expect("mkdir");
    for f in std::fs::read_dir(&bag).expect("ls") {
        let f = f.expect("entry").path();
        std::fs::copy(&f, copy.join(f.file_name().expect("name"))).expect("copy");
    }
    #[cfg(unix)]
    std::os::unix::fs::symlink(&copy, data.join("A/link")).expect("symlink");
    let manifest = data.join("manifest.toml");
    let original = std::fs::read_to_string(&manifest).expect("manifest");
    let mut cases = vec![
        ("../elsewhere/trial_01".to_string(), "`..`"),
        (s(&copy), "absolute"),
    ];
    if cfg!(unix) {
        cases.push(("A/link".to_string(), "symlink"));
    }
    for (path, why) in cases {
        std::fs::write(
            &manifest,
            original.replace("path = \"A/trial_01\"", &format!("path = {path:?}")),
        )
        .expect("write");
        let out = d.path().join("out");
        let o = run(&["learn", &s(&data), "--out", &s(&out)]);
        let e = stderr(&o);
        assert_eq!(code(&o), 1, "{path}: {e}");
        assert!(
            e.contains("manifest.toml") && e.contains(why) && e.contains("--allow-outside-paths"),
            "{path}: {e}"
        );
        assert!(!out.exists(), "{path}: wrote {:?}", tree(&out));
        // The user who means it says so.
        let o = run(&["inspect", "--allow-outside-paths", &s(&data)]);
        assert!(matches!(code(&o), 0 | 3), "{path}: {}", stderr(&o));
        assert!(!o.stdout.is_empty());
    }
}

#[test]
fn bag_metadata_leaving_the_bag_is_refused() {
    let d = tempfile::tempdir().expect("tmp");
    let data = tiny(d.path());
    let bag = data.join("A/trial_01");
    let meta = bag.join("metadata.yaml");
    let text = std::fs::read_to_string(&meta).expect("metadata");
    let file = std::fs::read_dir(&bag)
        .expect("ls")
        .map(|e| e.expect("entry").file_name().into_string().expect("utf-8"))
        .find(|n| n.ends_with(".mcap"))
        .expect("an mcap file");
    std::fs::rename(bag.join(&file), d.path().join(&file)).expect("move");
    std::fs::write(
        &meta,
        text.replace(&format!("- {file}"), &format!("- ../../../{file}")),
    )
    .expect("write");
    let o = run(&["inspect", &s(&bag)]);
    let e = stderr(&o);
    assert_ne!(code(&o), 0, "{e}");
    let json = run(&["inspect", "--json", &s(&bag)]);
    let all = format!("{e}{}", String::from_utf8_lossy(&json.stdout));
    assert!(
        all.contains("metadata.yaml") && all.contains("leaves the bag directory"),
        "{all}"
    );
}

/// Tag and attribute names of an HTML page whose text is escaped: every `<`
/// opens a tag. Script and style bodies are skipped.
fn tags_and_attributes(html: &str) -> Vec<(String, Vec<String>)> {
    let mut out = Vec::new();
    let mut rest = html;
    while let Some(i) = rest.find('<') {
        rest = &rest[i + 1..];
        if rest.starts_with("!--") {
            rest = rest.find("-->").map_or("", |j| &rest[j + 3..]);
            continue;
        }
        let end = rest.find('>').expect("tag closes");
        let tag = &rest[..end];
        rest = &rest[end + 1..];
        if tag.starts_with('/') {
            continue;
        }
        let tag = tag.trim_end_matches('/');
        let mut it = tag.splitn(2, |c: char| c.is_whitespace());
        let name = it.next().unwrap_or("").to_ascii_lowercase();
        let mut attrs = Vec::new();
        let mut a = it.next().unwrap_or("").trim();
        while !a.is_empty() {
            let stop = a.find(['=', ' ', '\n', '\t']).unwrap_or(a.len());
            attrs.push(a[..stop].to_ascii_lowercase());
            a = a[stop..].trim_start();
            if let Some(v) = a.strip_prefix('=') {
                let v = v.trim_start();
                a = match v.strip_prefix('"') {
                    Some(q) => &q[q.find('"').expect("attribute value closes") + 1..],
                    None => v.find(' ').map_or("", |j| &v[j..]),
                }
                .trim_start();
            }
        }
        if name == "script" || name == "style" {
            let close = format!("</{name}>");
            rest = rest.find(&close).map_or("", |j| &rest[j..]);
        }
        out.push((name, attrs));
    }
    out
}

/// CSV cells, quotes removed.
fn csv_cells(text: &str) -> Vec<String> {
    let mut cells = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            ('"', _) => quoted = !quoted,
            (',' | '\n', false) => cells.push(std::mem::take(&mut cur)),
            (c, _) => cur.push(c),
        }
    }
    cells.push(cur);
    cells
}

#[test]
fn hostile_names_reach_the_page_and_tables_only_as_text() {
    let d = tempfile::tempdir().expect("tmp");
    let data = tiny(d.path());
    // Working-position names come from the user's cell file and the
    // manifest's ground truth; both are free text.
    let xss = r#"Task 1\"><img src=x onerror=\"console.log('INJECTED')\">"#;
    let formula = r#"=HYPERLINK(\"http://example.invalid\",\"x\")"#;
    for f in ["cell.toml", "manifest.toml"] {
        let p = data.join(f);
        edit(&p, "\"Task 1\"", &format!("\"{xss}\""));
        edit(&p, "\"Task 2\"", &format!("\"{formula}\""));
    }
    // The run directory's name is shown as the page title.
    let parent = d.path().join("runs");
    let out = parent.join("r\"><svg onload=console.log('INJECTED2')>");
    let o = run(&["run", &s(&data), "--out", &s(&out), "--sweep", "0"]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    // Everything written is under --out.
    let written = tree(&parent);
    assert!(written.iter().all(|p| p.starts_with(&out)), "{written:?}");
    let page_path = out.join("report/index.html");
    let page = std::fs::read_to_string(&page_path).expect("page");
    assert!(
        page.contains("Task 1&quot;&gt;&lt;img"),
        "the name is shown, escaped"
    );
    let tags = tags_and_attributes(&page);
    let allowed_tags = [
        "!doctype",
        "html",
        "head",
        "meta",
        "title",
        "style",
        "body",
        "h1",
        "h2",
        "h3",
        "p",
        "ul",
        "li",
        "b",
        "code",
        "pre",
        "table",
        "thead",
        "tbody",
        "tr",
        "th",
        "td",
        "figure",
        "figcaption",
        "details",
        "nav",
        "div",
        "summary",
        "a",
        "script",
        "svg",
        "g",
        "rect",
        "line",
        "polyline",
        "polygon",
        "path",
        "circle",
        "text",
        "defs",
        "clippath",
        "span",
        "br",
    ];
    for (name, attrs) in &tags {
        assert!(
            allowed_tags.contains(&name.as_str()),
            "unexpected element <{name}>"
        );
        for a in attrs {
            assert!(
                !a.starts_with("on"),
                "event handler attribute {a} on <{name}>"
            );
        }
    }
    assert_eq!(
        tags.iter().filter(|t| t.0 == "script").count(),
        1,
        "one script"
    );
    assert!(page.contains("Content-Security-Policy"));
    // No CSV cell of the report is a formula.
    let mut tables = 0;
    for p in tree(&out.join("report/tables")) {
        if p.extension().is_some_and(|e| e == "csv") {
            tables += 1;
            let text = std::fs::read_to_string(&p).expect("csv");
            for c in csv_cells(&text) {
                let formula = c.starts_with(['=', '+', '-', '@', '\t', '\r']);
                assert!(
                    !formula || c.parse::<f64>().is_ok(),
                    "{}: formula cell {c:?}",
                    p.display()
                );
            }
            if text.contains("HYPERLINK") {
                assert!(text.contains("'=HYPERLINK"), "{}", p.display());
            }
        }
    }
    assert!(tables > 5, "{tables} tables");
    // The browser runs the page's own script (allowed by its hash: the
    // plots are counted) and nothing else.
    if let Some(log) = common::chromium_renders(&page_path) {
        assert!(!log.contains("INJECTED"), "an injected handler ran: {log}");
    }
}
